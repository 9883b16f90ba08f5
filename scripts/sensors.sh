#!/usr/bin/env bash
# docs/results.md, "Other sensors": the shipped graphs (trained on the HDL-64E twin only) and
# Scan Context on twins of KITTI 00 rendered as other sensors see it: a world seed no model
# was trained on (11), every 5th frame, clean and under moderate fog, snow and rain, scored by
# `itdnet eval` as the held-out table is (the protocol's 50 frames excluded: 10 of the twin's).
#
#   scripts/sensors.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
#
# Each step is skipped when done: DATA/sensors/SENSOR (the twin), DATA/sensors/SENSOR_weather
# (its weather), RUNS/sensors/SENSOR_WEATHER_ROW (the evaluations): remove RUNS/sensors after
# a change to the graphs, whose evaluations would otherwise be kept.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
# shellcheck source=scripts/datasets.sh
source scripts/datasets.sh
for sensor in hdl64 hdl32 vlp16 os1-64 vls128; do
    twin="$DATA/sensors/$sensor" weather="$DATA/sensors/${sensor}_weather"
    simulated "$twin" 00 ||
        $ITDNET simulate --world kitti --seed 11 --seq 00 --stride 5 --sensor "$sensor" --out "$twin"
    for kind in clean fog snow rain; do
        where=()
        if [ "$kind" != clean ]; then
            degraded "$weather/${kind}_moderate" ||
                $ITDNET weather "$twin" --out "$weather" --kind "$kind" --severity moderate \
                    --sensor "$sensor" --seed 11
            where=(--weather-root "$weather/${kind}_moderate")
        fi
        for row in "scancontext scancontext direct" "union itdnet union"; do
            read -r name descriptor mode <<<"$row"
            out="$RUNS/sensors/${sensor}_${kind}_$name"
            [ -f "$out/results.json" ] && continue
            args=(--dataset "$twin" ${where[@]+"${where[@]}"} --protocol kitti --seq 00 --weather "$kind"
                --exclude-recent 10 --descriptor "$descriptor" --mode "$mode" --sensor "$sensor"
                --out "$out")
            [ "$descriptor" = itdnet ] && args+=(--models onnx)
            "$ITDNET" eval "${args[@]}" >/dev/null
        done
    done
done
python3 scripts/sensors_table.py "$RUNS/sensors" docs/results.md
