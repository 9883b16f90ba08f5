#!/usr/bin/env bash
# docs/training.md, "Restoration on real scans": the real KITTI scans of ../shared/data/kitti
# under `itdnet weather` (seed 3, every kind and severity), queried by `itdnet query` against
# a map of three real places (00/000000, 05/000000, 07/000000, the shipped graphs) with each
# `--restore`: the nearest place, its distance, the match decision and whether the answer is
# the restored scan's. 00/000000 is in the map; 00/000005, 3.55 m on, is a revisit of it.
#
#   scripts/real_weather_queries.sh [OUT_DIR]          (default: runs/real_weather_queries)
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=$(realpath -m "${1:-runs/real_weather_queries}")
# shellcheck source=scripts/datasets.sh
source scripts/datasets.sh
KITTI=${ITDNET_SHARED:-../shared}/data/kitti/sequences
places=$OUT/places/sequences/00
mkdir -p "$places/velodyne" "$OUT/weather"
for i in 0 1 2; do
    scan=$KITTI/$(echo 00 05 07 | cut -d' ' -f$((i + 1)))/velodyne/000000.bin
    cp "$scan" "$places/velodyne/00000$i.bin"
done
cp "$KITTI/00/calib.txt" "$places/"
# Poses 1 km apart: three places, none a revisit of another.
printf '1 0 0 %s 0 1 0 0 0 0 1 0\n' 0 1000 2000 >"$places/poses.txt"
printf '%s\n' 0 0.1 0.2 >"$places/times.txt"
[ -d "$OUT/maps" ] || $ITDNET map build --dataset "$OUT/places" --seq 00 --descriptor itdnet --out "$OUT/maps" >/dev/null
printf '| scan | weather | --restore never | always | auto (the default) |\n|---|---|---|---|---|\n'
for scan in 00/000000 00/000005; do
    for kind in fog snow rain; do
        for severity in light moderate heavy; do
            degraded=$OUT/weather/${scan/\//_}_${kind}_$severity.bin
            [ -f "$degraded" ] || $ITDNET weather --kind "$kind" --severity "$severity" --seed 3 \
                --out "$degraded" "$KITTI/${scan%/*}/velodyne/${scan#*/}.bin" >/dev/null
            row="| $scan | $kind $severity |"
            for restore in never always auto; do
                row+=" $($ITDNET query --map "$OUT/maps" --k 1 --restore "$restore" "$degraded" | python3 -c '
import json, sys
a = json.load(sys.stdin)
top = a["places"][0]
place = ["00/000000", "05/000000", "07/000000"][top["frame"]]
decision = "match" if a["match"] else "no match"
restored = ", restored" if a["restored"] else ""
distance = top["distance"]
print(f"{place} {distance:.2f} {decision}{restored}")
') |"
            done
            echo "$row"
        done
    done
done
