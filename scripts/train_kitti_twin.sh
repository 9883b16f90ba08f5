#!/usr/bin/env bash
# The shipped models' training, start to end, on the kitti twin (onnx/MODEL_CARD.md):
# the twin and its weather, then Union, Direct and Separate at the same LPR steps, then the
# OverlapTransformer baseline, then the exports: Union to onnx/ (shipped), the others to
# RUNS/NAME/onnx (docs/results.md). Every step resumes or skips what is already done, so the
# script can be re-run after an interruption.
#
#   scripts/train_kitti_twin.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
# shellcheck source=scripts/twin_training.sh
source scripts/twin_training.sh

# Direct trains the LPR every epoch; Union and Separate every other epoch, so the three get
# the same LPR steps. Two stages: the short runs (Union 12 epochs, Direct 6, Separate 12),
# then Union and Direct resumed to twice their epochs (a warm restart of the cosine
# schedule). The stage-1 checkpoints are kept in RUNS/short.
if [ ! -d "$RUNS/short" ]; then
    train union union 12
    train direct direct 6
    train separate separate 12
    mkdir -p "$RUNS/short" && cp -r "$RUNS/union" "$RUNS/direct" "$RUNS/separate" "$RUNS/short/"
fi
train union union 24
train direct direct 12
train separate separate 24
# The OverlapTransformer-style baseline (lpr_model=ot) with the same LPR steps: alone on the
# weather scans, and on clean scans behind the Separate run's LDR (the paper's OT + ITDNet-D).
train ot_direct direct 12 --lpr_model=ot
train ot_separate separate 12 --lpr_model=ot --ldr_from="$(realpath "$RUNS/separate/ckpt.pt")"
export_run "$RUNS/union/ckpt.pt" onnx
for name in direct separate ot_direct ot_separate; do
    export_run "$RUNS/$name/ckpt.pt" "$RUNS/$name/onnx" "${TABLE_EXPORT[@]}"
done
