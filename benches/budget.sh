#!/usr/bin/env bash
# Issue 17's query budget: the end-to-end query per stage for the graphs the manifest of
# MODELS ships (default onnx/) and a 100k map's automatic index (`cargo bench --bench engine
# -- query`), compared with the medians recorded in benches/budget.json. Fails when a stage
# on the service's provider (OpenVINO) took over 20 % more median CPU time than recorded
# (CPU time, not wall: it counts the work, whatever the neighbours on a shared machine take),
# or when the total's wall p50 / p99 are over 10 / 20 ms on a machine whose load average was
# below 1. The bench runs three times: a stage's CPU time is the least of its three medians
# (OpenVINO's worker threads spin, and their spinning counts in the process's CPU time: the
# LDR's median moved from 8.4 to 11.7 ms between two runs of the same code here), the wall
# times are the middle run's. The CPU provider's rows are shown beside, not checked.
#
#   benches/budget.sh [MODELS]              # measure and check
#   benches/budget.sh [MODELS] --record     # measure and make these the recorded medians
#
# Take it on idle cores (`uptime` first): the check of the wall times is skipped, with a
# word, when the load average at the start was 1 or more.
set -euo pipefail
cd "$(dirname "$0")/.."
models=${1:-onnx}
record=${2:-}
runs=$(mktemp -d)
trap 'rm -rf "$runs"' EXIT
load=$(cut -d' ' -f1 /proc/loadavg)
for run in 1 2 3; do
    ITDNET_BENCH_MODELS=$models ITDNET_BENCH_JSON=$runs/$run.json cargo bench --bench engine -- query
done
# The three runs as one: per stage, the least CPU median and the middle run's wall times.
python3 - "$runs" <<'EOF'
import json, sys, pathlib
runs = [json.loads(p.read_text()) for p in sorted(pathlib.Path(sys.argv[1]).glob("?.json"))]
joined = {}
for stage in runs[0]:
    middle = sorted(runs, key=lambda r: r[stage]["wall_p50_ms"])[len(runs) // 2][stage]
    joined[stage] = middle | {"cpu_ms": min(r[stage]["cpu_ms"] for r in runs)}
pathlib.Path(sys.argv[1], "joined.json").write_text(json.dumps(joined, indent=2))
EOF
out=$runs/joined.json
if [ "$record" = --record ]; then
    python3 - "$out" "$models" "$load" benches/budget.json <<'EOF'
import json, os, sys
medians, models, load, path = json.load(open(sys.argv[1])), sys.argv[2], sys.argv[3], sys.argv[4]
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
manifest = json.load(open(f"{models}/manifest.json"))
graphs = {name: g["sha256"] for name, g in manifest["graphs"].items() if g}
record = {"machine": f"{cpu}, {os.cpu_count()} vCPUs",
          "load_average": float(load), "graphs": graphs, "stages": medians}
json.dump(record, open(path, "w"), indent=2)
print(f"recorded in {path}")
EOF
    exit 0
fi
python3 - "$out" "$load" benches/budget.json "$models" <<'EOF'
import json, sys
measured, load, recorded = json.load(open(sys.argv[1])), float(sys.argv[2]), json.load(open(sys.argv[3]))
manifest = json.load(open(f"{sys.argv[4]}/manifest.json"))
shipped = {name: g["sha256"] for name, g in manifest["graphs"].items() if g}
failures = []
# The medians guard these graphs only: another export's are no baseline for them.
if recorded["graphs"] != shipped:
    failures.append(
        f"the medians were recorded for other graphs ({recorded['graphs']}, measured {shipped}): "
        "record them for these with benches/budget.sh MODELS --record"
    )
print(f"recorded on {recorded['machine']} at load average {recorded['load_average']}")
print(f"\n| stage | recorded CPU ms | measured CPU ms | ratio |\n|---|---|---|---|")
for stage, was in recorded["stages"].items():
    now = measured[stage]
    ratio = now["cpu_ms"] / was["cpu_ms"] if was["cpu_ms"] > 0 else 1.0
    print(f"| {stage} | {was['cpu_ms']:.2f} | {now['cpu_ms']:.2f} | {ratio:.2f} |")
    # Stages under 0.5 ms are timer noise at this resolution: they count in the total.
    if stage.startswith("openvino/") and ratio > 1.2 and was["cpu_ms"] >= 0.5:
        failures.append(f"{stage}: CPU {now['cpu_ms']:.2f} ms against {was['cpu_ms']:.2f} recorded (+{100 * (ratio - 1):.0f} %)")
total = measured["openvino/total"]
if load < 1.0:
    for what, limit in (("wall_p50_ms", 10.0), ("wall_p99_ms", 20.0)):
        if total[what] > limit:
            failures.append(f"total {what} {total[what]:.2f} over the {limit:.0f} ms budget")
else:
    print(f"load average {load} at the start: the 10 / 20 ms wall budget was not checked")
print(f"\ntotal (openvino): wall p50 {total['wall_p50_ms']:.2f} ms, p99 {total['wall_p99_ms']:.2f} ms, CPU {total['cpu_ms']:.2f} ms")
if failures:
    print("\nREGRESSION:\n  " + "\n  ".join(failures))
    sys.exit(1)
print("within the budget and the recorded medians")
EOF
