#!/usr/bin/env bash
# docs/map.md, "A map's own match threshold": the held-out twin's 00 (world seed 11, every
# 5th frame) as a map of each descriptor, calibrated on its own revisits by `itdnet map
# calibrate` (--exclude-recent 10: the protocol's 50 frames at this stride); then the
# precision and recall that threshold and the graphs' own give on the same world's queries,
# clean and under moderate fog, snow and rain, from `itdnet eval`'s threshold sweep.
#
#   scripts/calibrate_twin.sh [DATA_DIR]          (default: data/calibrate_twin)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=$(realpath -m "${1:-data/calibrate_twin}")
# shellcheck source=scripts/datasets.sh
source scripts/datasets.sh
twin=$DATA/twin
simulated "$twin" 00 || $ITDNET simulate --world kitti --seed 11 --seq 00 --stride 5 --out "$twin"
for descriptor in itdnet scancontext; do
    maps=$DATA/maps_$descriptor
    [ -d "$maps" ] || $ITDNET map build --dataset "$twin" --seq 00 --descriptor "$descriptor" --out "$maps" >/dev/null
    SECONDS=0
    $ITDNET map calibrate --maps "$maps" --name 00 --exclude-recent 10 | tee "$DATA/calibration_$descriptor.json"
    echo "$descriptor: calibrated in $SECONDS s" >&2
done
for kind in clean fog snow rain; do
    where=(--weather "$kind" --mode direct)
    if [ "$kind" != clean ]; then
        degraded "$DATA/weather/${kind}_moderate" ||
            $ITDNET weather "$twin" --out "$DATA/weather" --kind "$kind" --severity moderate --seed 11 >/dev/null
        where=(--weather "$kind" --weather-root "$DATA/weather/${kind}_moderate" --mode auto)
    fi
    [ -f "$DATA/eval_$kind/results.json" ] ||
        $ITDNET eval --dataset "$twin" --protocol kitti --seq 00 --exclude-recent 10 --models onnx \
            "${where[@]}" --out "$DATA/eval_$kind" >/dev/null
done
python3 - "$DATA" <<'PY'
import json, sys
data = sys.argv[1]
own = json.load(open(f"{data}/calibration_itdnet.json"))["calibration"]["threshold"]
graphs = json.load(open("onnx/manifest.json"))["match_threshold"]
print("| queries | R@1 | at the map's own threshold: precision / recall (eval's sweep) | at the graphs': precision / recall |")
print("|---|---|---|---|")
for kind in ["clean", "fog", "snow", "rain"]:
    place = json.load(open(f"{data}/eval_{kind}/results.json"))["place"]
    cells = []
    for threshold in (own, graphs):
        accepted = [p for p in place["sweep"] if p["threshold"] <= threshold]
        p = accepted[-1] if accepted else {"precision": float("nan"), "recall": 0.0}
        cells.append(f"{p['precision']:.3f} / {p['recall']:.3f}")
    name = kind if kind == "clean" else f"{kind} moderate"
    print(f"| {name} | {place['recall@1']:.3f} | {cells[0]} ({own:.3f}) | {cells[1]} ({graphs:.3f}) |")
PY
