#!/usr/bin/env bash
# Issue 17's open-loop figures (BENCHMARKS.md, "Open loop"): a release server on loopback
# and itdnet-loadgen in open loop (requests fall due at a fixed rate whatever the answers
# do; each latency counts from when its request was due, so queueing is counted), at each
# rate for SECONDS, on two maps, one server at a time:
#
# - the default map, `kitti-07` (221 twin scans, built on the first start as make run does);
# - a 100k-scan map, `synthetic` (random keys of the graphs' size under the automatic index,
#   `cargo bench --bench engine -- fill`): its answers are no places, its search is a 100k map's.
#
# Two loads, each a traffic a fleet could send:
#
# - `mix`, restore=auto: the twin's every 5th scan of 07 under moderate and heavy fog, snow
#   and rain (270 scans from `itdnet weather`, in turn): a vehicle on the mapped road. A scan is
#   restored only when it finds no match as it came (decode, project, LPR, search; and
#   LDR, LPR, search again where needed), so on the 100k map, whose keys are no places,
#   every query is restored.
# - `fog`, restore=always: make run's demo query (the twin's scan 100 of 07 under moderate
#   fog), restored every time: decode, project, LDR, LPR, search.
#
#   benches/open_loop.sh [MODELS] [TWIN] [SECONDS] [RATES]
#   benches/open_loop.sh onnx out/twin 20 25,50,100,125,150
set -euo pipefail
cd "$(dirname "$0")/.."
models=${1:-onnx} twin=${2:-out/twin} seconds=${3:-20} rates=${4:-25,50,100,125,150}
scan=$twin/fog-07-000100.bin
bin=./target/release/itdnet
gen=./target/release/itdnet-loadgen
addr=127.0.0.1:18182
[ -f "$scan" ] || { echo "no $scan: make run (or make $scan) makes it" >&2; exit 1; }
work=$(mktemp -d)
pid=
trap '[ -n "$pid" ] && kill -TERM $pid 2>/dev/null; wait 2>/dev/null; rm -rf "$work"' EXIT

# Queries the server has restored so far (its LDR stage's count).
restored() {
    curl -s http://$addr/metrics | awk '/^itdnet_stage_duration_seconds_count[{]stage="ldr"[}]/ {n = $2} END {print n + 0}'
}

# One map: start the server on DATA (with any further serve options), run each load at
# every rate, stop.
run() {
    local data=$1 map=$2 key load
    shift 2
    $bin serve --addr $addr --data "$data" --models "$models" "$@" > /dev/null 2> "$data/server.log" &
    pid=$!
    until curl -sf http://$addr/readyz > /dev/null; do sleep 0.5; done
    key=$($bin keys create --data "$data" --name bench --scope write)
    echo "# map $map: $(curl -s -H "Authorization: Bearer $key" http://$addr/v1/maps/$map)"
    for load in "mix $work/mix restore=auto" "fog $scan restore=always"; do
        read -r name scans params <<<"$load"
        before=$(restored)
        $gen --addr $addr --map "$map" --key "$key" --scan "$scans" --rate "$rates" --clients 64 \
            --seconds "$seconds" --params "k=5&$params" | sed "s/^{/{\"map\":\"$map\",\"load\":\"$name\",/"
        echo "# map $map, load $name: $(($(restored) - before)) queries restored (LDR) at all rates"
    done
    kill -TERM $pid
    wait $pid || true
    pid=
}

echo "# machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load $(cut -d' ' -f1-3 /proc/loadavg)"
mkdir -p "$work/default" "$work/100k" "$work/mix" "$work/weather"
for f in $(ls "$twin"/sequences/07/velodyne/*.bin | awk 'NR % 5 == 1'); do
    for kind in fog snow rain; do
        for severity in moderate heavy; do
            $bin weather "$f" --out "$work/weather/$kind-$severity-$(basename "$f")" --kind $kind \
                --severity $severity 2> /dev/null
        done
    done
done
mv "$work"/weather/*.bin "$work/mix/"
run "$work/default" kitti-07 --seed-dataset "$twin" --seed-seq 07 | tee "$work/lines"
ITDNET_BENCH_MODELS=$models cargo bench --bench engine -- fill "$work/100k" 100000
run "$work/100k" synthetic | tee -a "$work/lines"
python3 - "$work/lines" <<'PY'
import json, sys
print("\n| map | load | rate (q/s) | answered/s | p50 ms | p99 ms | errors |\n|---|---|---|---|---|---|---|")
for line in open(sys.argv[1]):
    if line.startswith("{"):
        r = json.loads(line)
        errors = r["requests"] - r["ok"]
        print(f"| {r['map']} | {r['load']} | {r['rate']:g} | {r['ok_per_s']} | {r['p50_ms']} | {r['p99_ms']} | {errors} |")
PY
