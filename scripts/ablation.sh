#!/usr/bin/env bash
# The ablation on the kitti twin: short Union runs (6 epochs: 3 LDR, 3 LPR), the full network and
# one variant per component switched off: FMX (the DDM's frequency mixers), SAG, MFT, WPN.
# Trains and exports RUNS/ablation/{full,no_fmx,no_sag,no_mft,no_wpn}; scripts/results.sh
# scores them.
#
#   scripts/ablation.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
# shellcheck source=scripts/twin_training.sh
source scripts/twin_training.sh

for variant in full no_fmx no_sag no_mft no_wpn; do
    ablate=${variant#no_}
    [ "$variant" = full ] && ablate=""
    train "ablation/$variant" union 6 --ablate="$ablate"
    [ -f "$RUNS/ablation/$variant/onnx/manifest.json" ] || export_run "$RUNS/ablation/$variant/ckpt.pt" "$RUNS/ablation/$variant/onnx" \
        "${TABLE_EXPORT[@]}"
done
