#!/usr/bin/env bash
# Issue 13's test: a kitti twin rendered with a world seed no model saw (11), 07 at every
# 2nd frame and 00 at every 5th, each under moderate fog, snow and rain, scored by
# `itdnet eval` for Scan Context, the shipped graphs (Union), the shipped graphs fused with
# Scan Context (itdnet-sc), Union and Direct at training seeds 1 and 2 besides the shipped
# seed 0, and the untrained initialisations; the table goes
# to docs/results.md ("Held-out world").
#
#   scripts/heldout_twin.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
#
# Rows: name, descriptor, mode, models. A row whose export folder is missing is skipped;
# a row already scored (RUNS/heldout/SEQ_WEATHER_ROW/results.json) is kept.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
# shellcheck source=scripts/datasets.sh
source scripts/datasets.sh
SIM="$DATA/heldout11"
if ! simulated "$SIM" 07 00; then
    $ITDNET simulate --world kitti --seed 11 --seq 07 --stride 2 --out "$SIM"
    $ITDNET simulate --world kitti --seed 11 --seq 00 --stride 5 --out "$SIM"
fi
for kind in fog snow rain; do
    degraded "$DATA/heldout11_weather/${kind}_moderate" ||
        $ITDNET weather "$SIM" --out "$DATA/heldout11_weather" --kind "$kind" --severity moderate --seed 11
done
# The graphs shipped before issue 13's training recipe, and those of recipe C (before the
# grid), for the comparison.
for row in "previous a506a70" "recipe_c 11e0b6a"; do
    read -r name commit <<<"$row"
    if [ ! -f "$RUNS/$name/manifest.json" ]; then
        mkdir -p "$RUNS/$name"
        for file in ldr.onnx lpr.onnx manifest.json; do git show "$commit:onnx/$file" >"$RUNS/$name/$file"; done
    fi
done
ROWS=(
    "scancontext scancontext direct -"
    "previous itdnet union $RUNS/previous"
    "recipe_c itdnet union $RUNS/recipe_c"
    "union itdnet union onnx"
    "union_raw itdnet direct onnx"
    "auto itdnet auto onnx"
    "fused itdnet-sc union onnx"
    "union_seed1 itdnet union $RUNS/union_seed1/onnx"
    "union_seed2 itdnet union $RUNS/union_seed2/onnx"
    "direct itdnet direct $RUNS/direct/onnx"
    "direct_seed1 itdnet direct $RUNS/direct_seed1/onnx"
    "direct_seed2 itdnet direct $RUNS/direct_seed2/onnx"
    "untrained0 itdnet direct $RUNS/untrained/seed0"
    "untrained1 itdnet direct $RUNS/untrained/seed1"
    "untrained2 itdnet direct $RUNS/untrained/seed2"
)
scripts/untrained.sh "$RUNS"
declare -A EXCLUDE=([00]=10 [07]=25)  # the protocol's 50 source frames at strides 5 and 2
for seq in 00 07; do
    for weather in fog snow rain; do
        for row in "${ROWS[@]}"; do
            read -r name descriptor mode models <<<"$row"
            out="$RUNS/heldout/${seq}_${weather}_$name"
            [ -f "$out/results.json" ] && continue
            [ "$models" != - ] && [ ! -f "$models/manifest.json" ] && continue
            args=(--dataset "$SIM" --weather-root "$DATA/heldout11_weather/${weather}_moderate"
                --protocol kitti --seq "$seq" --weather "$weather" --exclude-recent "${EXCLUDE[$seq]}"
                --mode "$mode" --descriptor "$descriptor" --out "$out")
            [ "$models" != - ] && args+=(--models "$models")
            "$ITDNET" eval "${args[@]}" >/dev/null
        done
    done
done
.venv/bin/python scripts/heldout_table.py "$RUNS/heldout" docs/results.md
# The shipped graphs' card quotes this table: regenerate it with the table.
if [ -f "$RUNS/union/ckpt.pt" ]; then
    (cd training && ../.venv/bin/python -m itdnet_training.model_card --checkpoint="$(realpath "$RUNS/union/ckpt.pt")")
fi
