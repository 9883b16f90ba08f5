#!/usr/bin/env bash
# The untrained initialisations of the shipped LPR (the `bev` preset at seeds 0, 1 and 2;
# seed 0 is the shipped graphs' own), exported as the regression rows' graphs to
# RUNS/untrained/seedN, each skipped when already there (18 s each on two cores).
#
#   scripts/untrained.sh [RUNS_DIR]          (default: runs)
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs}
if [ ! -x .venv/bin/python ]; then
    echo "scripts/untrained.sh: no .venv (make venv makes it): the untrained rows are left out" >&2
    exit 0
fi
for seed in 0 1 2; do
    out=$(realpath -m "$RUNS/untrained/seed$seed")
    [ -f "$out/manifest.json" ] ||
        (cd training && ../.venv/bin/python -m itdnet_training.export --preset=bev --seed=$seed \
            --columns=256 --threshold=1.0 --runs=5 --out="$out")
done
