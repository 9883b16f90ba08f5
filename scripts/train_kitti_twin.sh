#!/usr/bin/env bash
# The shipped models' training, start to end, on the kitti twin (onnx/MODEL_CARD.md):
# the twin and its weather, then Union, Direct and Separate at the same LPR steps, then the
# exports: Union to onnx/ (shipped), Direct and Separate to RUNS/NAME/onnx (docs/results.md). Every step resumes or skips what is already done, so the script can
# be re-run after an interruption.
#
#   scripts/train_kitti_twin.sh [DATA_DIR [RUNS_DIR]]          (defaults: data, runs)
#
# Sized for the 2-core development machine (BENCHMARKS.md has the wall times): training
# sequences at every 8th frame, test sequences 07 at every 2nd and 00 at every 5th, images
# of 64 x 256, the `small` preset. Extra `--key=value` arguments in TRAIN_ARGS go to every
# training run.
set -euo pipefail
cd "$(dirname "$0")/.."
DATA=${1:-data}
RUNS=${2:-runs}
ITDNET=target/release/itdnet
PYTHON=$PWD/.venv/bin/python

[ -x "$ITDNET" ] || cargo build --release
if [ ! -d "$DATA/kitti/sequences/10" ]; then
    $ITDNET simulate --world kitti --seq 03,04,05,06,08,09,10 --stride 8 --out "$DATA/kitti"
    $ITDNET simulate --world kitti --seq 07 --stride 2 --out "$DATA/kitti"
    $ITDNET simulate --world kitti --seq 00 --stride 5 --out "$DATA/kitti"
fi
[ -d "$DATA/weather/train/rain_mixed" ] || $ITDNET weather-twin "$DATA/kitti" --out "$DATA/weather" --split train
[ -d "$DATA/weather/test/rain_mixed" ] || $ITDNET weather-twin "$DATA/kitti" --out "$DATA/weather" --split test

W=$(realpath "$DATA/weather")
COMMON=(
    --clean="$(realpath "$DATA/kitti")"
    --degraded="$W/train/snow_mixed,$W/train/fog_mixed,$W/train/rain_mixed"
    --val_degraded="$W/test/snow_mixed"
    --columns=256 --crop_columns=256 --preset=small --bf16=True
    --positives=1 --negatives=2 --batch=6 --steps=60
    --lr_lpr=3e-4 --lr_ldr=5e-4 --warmup_epochs=4
    --cache="$(realpath -m "$DATA/cache")" --workers=2
    ${TRAIN_ARGS:-}
)
# Direct trains the LPR every epoch; Union and Separate every other epoch, so the three get
# the same LPR steps. Two stages: the short runs (Union 12 epochs, Direct 6, Separate 12),
# then Union and Direct resumed to twice their epochs (a warm restart of the cosine
# schedule). The stage-1 checkpoints are kept in RUNS/short.
train() {  # name mode epochs
    local out resume=False
    out=$(realpath -m "$RUNS/$1")
    [ -f "$out/ckpt.pt" ] && resume=True
    (cd training && $PYTHON -m itdnet_training.train "${COMMON[@]}" --mode="$2" --epochs="$3" \
        --out="$out" --resume=$resume)
}
export_run() {  # checkpoint out
    local checkpoint out
    checkpoint=$(realpath "$1") out=$(realpath -m "$2")
    (cd training && $PYTHON -m itdnet_training.export --checkpoint="$checkpoint" --out="$out" --runs=20)
}
if [ ! -d "$RUNS/short" ]; then
    train union union 12
    train direct direct 6
    train separate separate 12
    mkdir -p "$RUNS/short" && cp -r "$RUNS/union" "$RUNS/direct" "$RUNS/separate" "$RUNS/short/"
fi
train union union 24
train direct direct 12
# Separate stays at stage 1 (12 epochs) in the shipped results: its resumed run was stopped
# for time (onnx/MODEL_CARD.md). SEPARATE_EPOCHS=24 resumes it like the others.
train separate separate "${SEPARATE_EPOCHS:-12}"
export_run "$RUNS/union/ckpt.pt" onnx
export_run "$RUNS/direct/ckpt.pt" "$RUNS/direct/onnx"
export_run "$RUNS/separate/ckpt.pt" "$RUNS/separate/onnx"
