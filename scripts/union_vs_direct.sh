#!/usr/bin/env bash
# Issue 5's check: a short Union run against a short Direct run with the same LPR steps
# (Union 12 epochs, 6 of them LPR; Direct 6), on the kitti twin at one seed, scored by the
# Python evaluator on the held-out sequences 00 and 07 under snow, fog and rain.
#
#   scripts/union_vs_direct.sh SEED [DATA_DIR [RUNS_DIR]]     (defaults: data, runs)
#
# Writes RUNS/seedSEED/{union,direct} (checkpoints, curves.png) and RUNS/seedSEED/compare.txt
# (one JSON line per checkpoint, sequence and weather, then a Markdown table). Seed 0's
# runs are the first stage of scripts/train_kitti_twin.sh (RUNS/short).
set -euo pipefail
cd "$(dirname "$0")/.."
SEED=${1:?usage: scripts/union_vs_direct.sh SEED [DATA_DIR [RUNS_DIR]]}
DATA=${2:-data}
RUNS=${3:-runs}
# shellcheck source=scripts/twin_training.sh
source scripts/twin_training.sh

train "seed$SEED/union" union 12 --seed="$SEED"
train "seed$SEED/direct" direct 6 --seed="$SEED"
# The twin keeps every 5th frame of 00 and every 2nd of 07: the protocol's 50 excluded
# frames are 10 and 25 of them.
for seq_exclude in 00:10 07:25; do
    (cd training && "$PYTHON" -m itdnet_training.evaluate --clean="$(realpath "$DATA/kitti")" \
        --weather="$W" --sequences="${seq_exclude%:*}" --exclude_recent="${seq_exclude#*:}" \
        --cache="$(realpath -m "$DATA/cache")" \
        "$(realpath "$RUNS/seed$SEED/union/ckpt.pt")" "$(realpath "$RUNS/seed$SEED/direct/ckpt.pt")")
done | tee "$RUNS/seed$SEED/compare.txt"
"$PYTHON" scripts/union_vs_direct_report.py "$RUNS" docs/union_vs_direct.md docs/results/union_vs_direct.png
