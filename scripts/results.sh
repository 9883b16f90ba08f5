#!/usr/bin/env bash
# docs/results.md: the paper's Weather-KITTI table on the kitti twin, every number from
# `itdnet eval` (Rust: decode, projection, the exported graphs through ONNX Runtime, metrics).
#
#   scripts/results.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
#
# Expects what scripts/train_kitti_twin.sh leaves: DATA/kitti (clean twin), DATA/weather
# (its weather twin), the shipped Union graphs in onnx/, and the exports of the Direct and
# Separate runs in RUNS/{direct,separate}/onnx. Per-run outputs (results.json, Recall@N,
# PR and FSS figures, descriptors) go to RUNS/eval/SEQ_WEATHER_ROW.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
ITDNET=target/release/itdnet
[ -x "$ITDNET" ] || cargo build --release
# The protocol excludes the 50 frames before a query; the twin keeps every 2nd frame of 07
# and every 5th of 00 (train_kitti_twin.sh), so that is ceil(50 / stride) of its frames.
declare -A EXCLUDE=([00]=10 [07]=25)
# name, descriptor, mode, models
ROWS=(
    "scancontext scancontext direct -"
    "direct itdnet direct $RUNS/direct/onnx"
    "separate itdnet separate $RUNS/separate/onnx"
    "union itdnet union onnx"
)
for seq in 00 07; do
    for weather in snow fog rain; do
        for row in "${ROWS[@]}"; do
            read -r name descriptor mode models <<<"$row"
            out=$RUNS/eval/${seq}_${weather}_$name
            [ -f "$out/results.json" ] && continue
            args=(--dataset "$DATA/kitti" --weather-root "$DATA/weather" --protocol kitti --seq "$seq"
                --weather "$weather" --mode "$mode" --descriptor "$descriptor"
                --exclude-recent "${EXCLUDE[$seq]}" --out "$out")
            [ "$models" != - ] && args+=(--models "$models")
            "$ITDNET" eval "${args[@]}" >/dev/null
        done
    done
done
python3 scripts/results_table.py "$RUNS/eval" docs/results.md
mkdir -p docs/results
for name in scancontext union; do
    cp "$RUNS/eval/07_snow_$name/recall_at_n.png" "docs/results/recall_at_n_07_snow_$name.png"
done
cp "$RUNS/eval/07_snow_union/fss_matrix.png" docs/results/fss_matrix_07_snow_union.png
echo "wrote docs/results.md"
