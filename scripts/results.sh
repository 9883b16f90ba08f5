#!/usr/bin/env bash
# docs/results.md: the paper's tables on the synthetic twins, every number from `itdnet eval`
# (Rust: decode, projection, the exported graphs through ONNX Runtime, metrics).
#
#   scripts/results.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
#
# Scores the shipped graphs (onnx/), their untrained initialisations (three seeds, exported
# by scripts/untrained.sh) and Scan Context, and the exports of the other runs of
# scripts/train_kitti_twin.sh (RUNS/NAME/onnx) where they are there: a row whose export is
# missing is left out. Renders the kitti twin's test sequences and their weather twin, and
# the apollo and boreas twins and their weather, when missing (about 40 minutes on two
# cores from nothing). Per-run outputs (results.json, Recall@N, PR and FSS figures,
# descriptors) go to RUNS/eval/SET_WEATHER_ROW; a run already there is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
# shellcheck source=scripts/datasets.sh
source scripts/datasets.sh
# name, descriptor, mode, models: the paper's rows, training-free first.
ROWS=(
    "scancontext scancontext direct -"
    "ot_direct itdnet direct $RUNS/ot_direct/onnx"
    "direct itdnet direct $RUNS/direct/onnx"
    "ot_separate itdnet separate $RUNS/ot_separate/onnx"
    "separate itdnet separate $RUNS/separate/onnx"
    "union itdnet union onnx"
    "union_raw itdnet direct onnx"
    "auto itdnet auto onnx"
    "fused itdnet-sc union onnx"
    "untrained0 itdnet direct $RUNS/untrained/seed0"
    "untrained1 itdnet direct $RUNS/untrained/seed1"
    "untrained2 itdnet direct $RUNS/untrained/seed2"
)
# The ablation (scripts/ablation.sh): the full network and each variant at 6 epochs.
ABLATION=(
    "full itdnet union $RUNS/ablation/full/onnx"
    "no_fmx itdnet union $RUNS/ablation/no_fmx/onnx"
    "no_sag itdnet union $RUNS/ablation/no_sag/onnx"
    "no_mft itdnet union $RUNS/ablation/no_mft/onnx"
    "no_wpn itdnet union $RUNS/ablation/no_wpn/onnx"
)
evaluate() {  # rows prefix, then itdnet eval arguments: each of the rows into PREFIX_ROW
    local -n rows=$1
    local prefix=$2 name descriptor mode models
    shift 2
    for row in "${rows[@]}"; do
        read -r name descriptor mode models <<<"$row"
        [ -f "${prefix}_$name/results.json" ] && continue
        [ "$models" != - ] && [ ! -f "$models/manifest.json" ] && continue
        local args=("$@" --mode "$mode" --descriptor "$descriptor" --out "${prefix}_$name")
        [ "$models" != - ] && args+=(--models "$models")
        "$ITDNET" eval "${args[@]}" >/dev/null
    done
}

# The ablation's rows whose runs scripts/ablation.sh has exported.
ABLATION_DONE=()
for row in "${ABLATION[@]}"; do
    read -r _ _ _ models <<<"$row"
    [ ! -f "$models/manifest.json" ] || ABLATION_DONE+=("$row")
done

# The regression rows: the shipped LPR's untrained initialisations.
scripts/untrained.sh "$RUNS"

# The kitti twin's test sequences as scripts/twin_training.sh renders them, and their
# weather twin.
simulated "$DATA/kitti" 07 || $ITDNET simulate --world kitti --seq 07 --stride 2 --out "$DATA/kitti"
simulated "$DATA/kitti" 00 || $ITDNET simulate --world kitti --seq 00 --stride 5 --out "$DATA/kitti"
degraded "$DATA/weather/test/"{snow,fog,rain}_mixed ||
    $ITDNET weather-twin "$DATA/kitti" --out "$DATA/weather" --split test

# Weather-KITTI: the protocol excludes the 50 frames before a query; the twin keeps every
# 2nd frame of 07 and every 5th of 00 (train_kitti_twin.sh), so that is ceil(50 / stride).
declare -A EXCLUDE=([00]=10 [07]=25)
for seq in 00 07; do
    for weather in snow fog rain; do
        kitti=(--dataset "$DATA/kitti" --weather-root "$DATA/weather" --protocol kitti --seq "$seq"
            --weather "$weather" --exclude-recent "${EXCLUDE[$seq]}")
        evaluate ROWS "$RUNS/eval/${seq}_$weather" "${kitti[@]}"
        evaluate ABLATION_DONE "$RUNS/eval/${seq}_$weather" "${kitti[@]}"
    done
done

# Weather-Apollo: run 01 under moderate weather against the clean run 00, with the models
# trained on the kitti twin, unchanged (the same sensor, as in the paper).
simulated "$DATA/apollo" 00 01 || $ITDNET simulate --world apollo --stride 5 --out "$DATA/apollo"
for weather in snow fog rain; do
    degraded "$DATA/apollo_weather/${weather}_moderate" ||
        $ITDNET weather "$DATA/apollo" --out "$DATA/apollo_weather" --kind "$weather" --sequences 01
    evaluate ROWS "$RUNS/eval/apollo_$weather" --dataset "$DATA/apollo" \
        --weather-root "$DATA/apollo_weather/${weather}_moderate" --protocol apollo --weather "$weather"
done

# Boreas: runs 01 (forward) and 02 (reverse) in heavy snow against the clean run 00. Its
# 128-beam scans are read as a vls128 map reads them (no Boreas-trained model): the 64 rows
# of the kitti models' image over the vls128's own vertical field, its 8-bit intensities
# (full scale 255) read as reflectance.
simulated "$DATA/boreas" 00 01 02 || $ITDNET simulate --world boreas --stride 5 --out "$DATA/boreas"
degraded "$DATA/boreas_weather/snow_heavy" ||
    $ITDNET weather "$DATA/boreas" --out "$DATA/boreas_weather" --kind snow --severity heavy \
        --sequences 01,02 --sensor vls128
for level in easy hard; do
    evaluate ROWS "$RUNS/eval/boreas-${level}_snow" --dataset "$DATA/boreas" \
        --weather-root "$DATA/boreas_weather/snow_heavy" --protocol boreas --boreas "$level" --weather snow \
        --sensor vls128
done

python3 scripts/results_table.py "$RUNS/eval" docs/results.md
mkdir -p docs/results
for name in scancontext union; do
    cp "$RUNS/eval/07_snow_$name/recall_at_n.png" "docs/results/recall_at_n_07_snow_$name.png"
done
cp "$RUNS/eval/apollo_rain_union/recall_at_n.png" docs/results/recall_at_n_apollo_rain_union.png
cp "$RUNS/eval/07_snow_union/fss_matrix.png" docs/results/fss_matrix_07_snow_union.png
echo "wrote docs/results.md"
