#!/usr/bin/env bash
# The ablation on the kitti twin: Union at stage-1 length (12 epochs, as RUNS/short/union)
# with one component switched off: FMX (the DDM's frequency mixers), SAG, MFT or WPN.
# Exports each to RUNS/no_PART/onnx; scripts/results.sh scores them against the full
# network at the same length (RUNS/short/union, exported here when it is not yet).
#
#   scripts/ablation.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
# shellcheck source=scripts/twin_training.sh
source scripts/twin_training.sh

[ -f "$RUNS/short/union/onnx/manifest.json" ] || export_run "$RUNS/short/union/ckpt.pt" "$RUNS/short/union/onnx"
for part in fmx sag mft wpn; do
    train "no_$part" union 12 --ablate="$part"
    [ -f "$RUNS/no_$part/onnx/manifest.json" ] || export_run "$RUNS/no_$part/ckpt.pt" "$RUNS/no_$part/onnx"
done
