# Sourced by the training scripts: the kitti twin's training settings, and `train` and
# `export_run`, which resume or skip what is already done. Needs DATA and RUNS set.
#
# Sized for the 2-core development machine (BENCHMARKS.md has the wall times): training
# sequences at every 4th frame, test sequences 07 at every 2nd and 00 at every 5th, images
# of 64 x 256 (LDR crops of 128 columns), the `bev` preset. The recipe is docs/training.md's
# (recipe C): batches of 16 places in three views (degraded, clean, a clean revisit),
# multi-similarity loss over all pairs, hard negatives mined over the training set each
# epoch, two worlds, and half the clean revisit views cut beyond a random range as fog cuts
# them; the precision is measured, not assumed.
# Extra `--key=value` arguments in TRAIN_ARGS go to every training run.
PYTHON="$PWD/.venv/bin/python"

# shellcheck source=scripts/datasets.sh
source scripts/datasets.sh
if ! simulated "$DATA/kitti" 03 04 05 06 08 09 10 07 00; then
    $ITDNET simulate --world kitti --seq 03,04,05,06,08,09,10 --stride 4 --out "$DATA/kitti"
    $ITDNET simulate --world kitti --seq 07 --stride 2 --out "$DATA/kitti"
    $ITDNET simulate --world kitti --seq 00 --stride 5 --out "$DATA/kitti"
fi
# A second world (seed 1) of the training sequences, clean only: revisits in other
# surroundings, without another 29 GB of weather twin.
simulated "$DATA/kitti_w1" 03 04 05 06 08 09 10 ||
    $ITDNET simulate --world kitti --seed 1 --seq 03,04,05,06,08,09,10 --stride 4 --out "$DATA/kitti_w1"
for split in train test; do
    degraded "$DATA/weather/$split/"{snow,fog,rain}_mixed ||
        $ITDNET weather-twin "$DATA/kitti" --out "$DATA/weather" --split "$split"
done

W=$(realpath "$DATA/weather")
COMMON=(
    --clean="$(realpath "$DATA/kitti"),$(realpath "$DATA/kitti_w1")"
    --degraded="$W/train/snow_mixed,$W/train/fog_mixed,$W/train/rain_mixed;"
    --far_loss=0.5
    --val_degraded="$W/test/snow_mixed"
    --columns=256 --crop_columns=128 --preset=bev
    --batch=16 --steps=150 --revisit_gap=13 --exclude_recent=25
    --lr_lpr=1e-3 --lr_ldr=5e-4 --warmup_epochs=4
    --cache="$(realpath -m "$DATA/cache")" --workers=2
    ${TRAIN_ARGS:-}
)

train() {  # name mode epochs [--key=value ...]: trains RUNS/name, resuming its checkpoint
    local out resume=False
    out=$(realpath -m "$RUNS/$1")
    [ -f "$out/ckpt.pt" ] && resume=True
    (cd training && "$PYTHON" -m itdnet_training.train "${COMMON[@]}" --mode="$2" --epochs="$3" \
        --out="$out" --resume=$resume "${@:4}")
}

export_run() {  # checkpoint out [--key=value ...]
    local checkpoint out
    checkpoint=$(realpath "$1") out=$(realpath -m "$2")
    (cd training && "$PYTHON" -m itdnet_training.export --checkpoint="$checkpoint" --out="$out" --runs=20 "${@:3}")
}

# Exports that only `itdnet eval` reads (the tables) are never served: eval sweeps its own
# threshold for F1max, and a run whose validation found no true match has no F1max
# threshold to calibrate the manifest's from. These get the exporter's neutral 1.0.
TABLE_EXPORT=(--threshold=1.0)
