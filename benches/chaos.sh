#!/usr/bin/env bash
# The chaos suite's long form (tests/chaos.rs, issue 14; figures in BENCHMARKS.md and
# docs/service.md): 80 slow bodies and 200 slowloris at once beside open-loop queries at
# the server's default limits, 20 kill -9 cycles under upload load, and every other
# scenario of the short form. Release build; one scenario at a time, so that the figures
# are not shared with another; each scenario prints its figures (`chaos: {json}`), the
# server's peak resident memory (VmHWM) among them.
#
#   benches/chaos.sh            (about 3 minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
echo "# machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load $(cut -d' ' -f1-3 /proc/loadavg)"
ITDNET_CHAOS=long cargo test --release --test chaos -- --test-threads 1 --nocapture 2>&1 |
    grep -E '^(chaos:|test |test result)'
