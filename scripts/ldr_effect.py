"""What an export's LDR does to weather scans, and what restoring could be worth to its LPR:
docs/training.md, "What the LDR does to a scan".

    .venv/bin/python scripts/ldr_effect.py --models onnx --clean data/kitti --seq 07 --every 5 \\
        data/weather/test/fog_mixed data/weather/test/snow_mixed data/weather/test/rain_mixed

For each weather tree (the frames of the clean tree under a weather): how the
LDR moves the returns it keeps (median, metres), the share of empty pixels it fills and of
returns it drops; then the median distance a map ranks by (the grids' at their best shift)
between the LPR's description of the scan and of its clean scan, for the scan as it came,
restored, and two oracles that know the clean scan: the weather's returns (those more than
1 m from the clean scene's, as training labels them) dropped, or replaced by the clean scene.
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "training"))
from itdnet_training.data import ImageCache, Split
from itdnet_training.datasets import open_sequence
from itdnet_training.metrics import to_clean
from itdnet_training.models import LDR, LPR, LDRConfig, LPRConfig
from itdnet_training.projection import EMPTY, Projection
from itdnet_training.train import load_graphs, load_weights, weather_returns


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--models", type=Path, default=Path("onnx"), help="export folder"
    )
    parser.add_argument("--clean", type=Path, required=True, help="the clean twin tree")
    parser.add_argument(
        "trees", type=Path, nargs="+", help="weather trees of the clean tree's frames"
    )
    parser.add_argument("--seq", default="07")
    parser.add_argument("--every", type=int, default=5, help="every N-th frame")
    parser.add_argument(
        "--cache", default="", help="range-image cache folder (train.py's)"
    )
    args = parser.parse_args()

    configs, weights = load_graphs(args.models)
    ldr, lpr = LDR(LDRConfig(**configs["ldr"])), LPR(LPRConfig(**configs["lpr"]))
    load_weights(ldr, weights["ldr"], str(args.models))
    load_weights(lpr, weights["lpr"], str(args.models))
    ldr.eval(), lpr.eval()
    projection = Projection(
        **json.loads((args.models / "manifest.json").read_text())["projection"]
    )
    images = ImageCache(projection, args.cache)
    r_max = projection.r_max

    def grids(x: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            return lpr(x, grid=True)[1].numpy()

    print(
        "| weather tree | kept returns moved (m) | pixels filled | returns dropped "
        "| to clean: as sent | restored | oracle: weather dropped | oracle: replaced by clean |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for tree in args.trees:
        split = Split(
            open_sequence("kitti", str(args.clean), args.seq),
            open_sequence("kitti", str(tree), args.seq),
            images,
            1,
        )
        frames = range(0, len(split), args.every)
        degraded = torch.from_numpy(np.stack([split.image(i, True) for i in frames]))
        clean = torch.from_numpy(np.stack([split.image(i, False) for i in frames]))
        with torch.no_grad():
            restored = ldr(degraded)
        came, now = degraded[:, :1] > 0, restored[:, :1] > 0
        kept = came & now
        moved = float(((restored - degraded)[:, :1][kept]).abs().median()) * r_max
        filled = float((~came & now).float().mean())
        dropped = float((came & ~now).sum() / came.sum())
        weather = weather_returns(degraded, clean, r_max)
        oracles = (
            torch.where(weather, torch.full_like(degraded, float(EMPTY)), degraded),
            torch.where(weather, clean, degraded),
        )
        reference = grids(clean)
        distances = [
            to_clean(None, None, grids(x), reference)
            for x in (degraded, restored, *oracles)
        ]
        print(
            f"| {tree.name} | {moved:.2f} | {100 * filled:.2f} % | {100 * dropped:.2f} % | "
            + " | ".join(f"{d:.3f}" for d in distances)
            + " |"
        )


if __name__ == "__main__":
    main()
