#!/usr/bin/env bash
# The service's load benchmark (BENCHMARKS.md, "Service"): a release server on loopback,
# itdnet-loadgen (src/bin/loadgen.rs) as the load generator, one real KITTI scan as every request.
#
#   benches/service.sh MODELS_DIR TWIN_DIR [SECONDS] [SOAK_SECONDS] [MAX_BATCH]
#
# TWIN_DIR is a KITTI-layout dataset with sequence 07 (make run renders out/twin).
set -euo pipefail
models=$1 twin=$2 seconds=${3:-20} soak=${4:-120} max_batch=${5:-8}
scan=../shared/data/kitti/sequences/07/velodyne/000000.bin
bin=./target/release/itdnet
gen=./target/release/itdnet-loadgen
data=$(mktemp -d)
addr=127.0.0.1:18181
trap 'kill -TERM $pid 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$data"' EXIT
$bin serve --addr $addr --data "$data" --models "$models" --seed-dataset "$twin" --seed-seq 07 \
    --max-batch "$max_batch" > /dev/null 2> "$data/server.log" &
pid=$!
until curl -sf http://$addr/readyz > /dev/null; do sleep 0.5; done
key=$($bin keys create --data "$data" --name bench --scope write)
echo "# machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load $(cut -d' ' -f1-3 /proc/loadavg)"
echo "# map kitti-07: $(curl -s -H "Authorization: Bearer $key" http://$addr/v1/maps/kitti-07)"
echo "# itdnet queries, restore=auto (LDR + LPR), max_batch=$max_batch"
$gen --addr $addr --map kitti-07 --key "$key" --scan $scan --clients 1,4,16 --seconds "$seconds" --params "k=5"
echo "# itdnet queries, restore=never (LPR only)"
$gen --addr $addr --map kitti-07 --key "$key" --scan $scan --clients 16 --seconds "$seconds" --params "k=5&restore=never"
echo "# itdnet uploads (LPR + durable commit), 16 clients"
$gen --addr $addr --map kitti-07 --key "$key" --scan $scan --clients 16 --seconds "$seconds" --mode upload
curl -s -X POST -H "Authorization: Bearer $key" -H 'content-type: application/json' \
    -d '{"id":"sc","descriptor":"scancontext"}' http://$addr/v1/maps > /dev/null
echo "# scancontext uploads, 16 clients"
$gen --addr $addr --map sc --key "$key" --scan $scan --clients 16 --seconds "$seconds" --mode upload
echo "# scancontext queries"
$gen --addr $addr --map sc --key "$key" --scan $scan --clients 1,4,16 --seconds "$seconds"
echo "# soak: itdnet queries, 4 clients, ${soak} s; server RSS (kB) every 10 s"
$gen --addr $addr --map kitti-07 --key "$key" --scan $scan --clients 4 --seconds "$soak" &
gen_pid=$!
rss=""
while kill -0 $gen_pid 2> /dev/null; do
    rss="$rss $(grep VmRSS /proc/$pid/status | awk '{print $2}')"
    sleep 10
done
wait $gen_pid
echo "# rss_kb:$rss"
