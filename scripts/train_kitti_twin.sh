#!/usr/bin/env bash
# The shipped models' training, start to end, on the kitti twin (onnx/MODEL_CARD.md,
# docs/training.md): the twin and its weather, then Union (exported to onnx/, shipped) and
# Direct at the same LPR steps, the untrained initialisations (the regression rows), then
# the baselines: Separate and the OverlapTransformer-style LPR. Every step resumes or skips
# what is already done, so the script can be re-run after an interruption, and each run is
# exported as soon as it ends.
#
#   scripts/train_kitti_twin.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
# shellcheck source=scripts/twin_training.sh
source scripts/twin_training.sh

# Direct trains the LPR every epoch; Union and Separate every other epoch, so they get the
# same LPR steps at twice the epochs.
train union union 12
# Shipped without a fused threshold: the graphs' own grid ranks better than itdnet-sc on the
# held-out world (docs/training.md, recipe D), so the default map is `itdnet`.
# scripts/calibrate_fusion.py adds one for those who want itdnet-sc maps.
export_run "$RUNS/union/ckpt.pt" onnx
train direct direct 6
export_run "$RUNS/direct/ckpt.pt" "$RUNS/direct/onnx" "${TABLE_EXPORT[@]}"
# Union against Direct over three training seeds (issue 13's bar), the shipped one included.
for seed in 1 2; do
    for run in "union union 12" "direct direct 6"; do
        read -r name mode epochs <<<"$run"
        train "${name}_seed$seed" "$mode" "$epochs" --seed=$seed
        export_run "$RUNS/${name}_seed$seed/ckpt.pt" "$RUNS/${name}_seed$seed/onnx" "${TABLE_EXPORT[@]}"
    done
done
scripts/untrained.sh "$RUNS"
train separate separate 12
# The OverlapTransformer-style baseline (lpr_model=ot) with the same LPR steps: alone on the
# weather scans, and on clean scans behind the Separate run's LDR (the paper's OT + ITDNet-D).
train ot_direct direct 6 --lpr_model=ot
train ot_separate separate 6 --lpr_model=ot --ldr_from="$(realpath "$RUNS/separate/ckpt.pt")"
for name in separate ot_direct ot_separate; do
    export_run "$RUNS/$name/ckpt.pt" "$RUNS/$name/onnx" "${TABLE_EXPORT[@]}"
done
