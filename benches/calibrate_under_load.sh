#!/usr/bin/env bash
# BENCHMARKS.md, "A map calibrated while the service runs": a release server with a Scan
# Context map of the held-out twin's 00 (909 scans, rendered when missing), queried open
# loop at 20 queries/s (itdnet-loadgen) first alone, then while
# `POST /v1/maps/00/calibration` runs.
#
#   benches/calibrate_under_load.sh [DATA_DIR]          (default: data)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
# shellcheck source=scripts/datasets.sh
source scripts/datasets.sh
gen=./target/release/itdnet-loadgen
[ -x $gen ] || cargo build --release --bin itdnet-loadgen
SIM="$DATA/heldout11"
simulated "$SIM" 00 || $ITDNET simulate --world kitti --seed 11 --seq 00 --stride 5 --out "$SIM"
data=$(mktemp -d)
addr=127.0.0.1:18182
pid=
trap '[ -n "$pid" ] && kill -TERM $pid 2>/dev/null; wait 2>/dev/null; rm -rf "$data"' EXIT
$ITDNET map build --dataset "$SIM" --seq 00 --descriptor scancontext --out "$data/maps" >/dev/null
key=$($ITDNET keys create --data "$data" --name bench --scope write)
$ITDNET serve --addr $addr --data "$data" >/dev/null 2>"$data/server.log" &
pid=$!
until curl -sf http://$addr/readyz >/dev/null; do sleep 0.5; done
scan=$SIM/sequences/00/velodyne/000450.bin
query=(--addr $addr --map 00 --key "$key" --scan "$scan" --rate 20 --clients 4)
echo "# machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "# queries, no calibration running"
$gen "${query[@]}" --seconds 10
echo "# queries while the map is calibrated (exclude_recent 10)"
curl -s -X POST -H "Authorization: Bearer $key" -H 'Content-Type: application/json' \
    -d '{"exclude_recent": 10}' -w ' in %{time_total} s' \
    http://$addr/v1/maps/00/calibration >"$data/calibration.json" &
calibrating=$!
sleep 0.5
$gen "${query[@]}" --seconds 15
wait $calibrating
echo "# calibration: $(cat "$data/calibration.json")"
