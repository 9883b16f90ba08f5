"""Where weather lands in the bird's-eye grid the LPR reads (training/itdnet_training/models/
bev.py), and how far a training-free spectrum of that grid gets: docs/training.md, "Weather
in the bird's-eye grid".

    .venv/bin/python scripts/grid_weather.py --twin data/heldout11 \\
        --weather data/heldout11_weather --seq 00 --exclude 10 [--rings 0:20,4:15] [--frequencies 8]

For the sequence's clean scans and the same scans under each moderate weather, prints the
mean height (m) and occupancy of each ring of the polar grid, computed from the 64 x 256 range
image exactly as the graph computes it; then R@1 of a training-free descriptor per ring
range: the |DFT| along the azimuth of each ring's maximum heights (the 8 lowest bins, the
branch's, or `--frequencies`), L2-normalised, nearest clean scan by euclidean distance, true within 5 m, frames
within `--exclude` of the query excluded.
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "training"))
from itdnet_training.models.bev import BEVConfig, PolarGrid
from itdnet_training.points import read
from itdnet_training.projection import Projection

WEATHERS = ("fog", "snow", "rain")


def grids(scans: list[Path], projection: Projection) -> np.ndarray:
    """(N, 2, rings, sectors): max height and occupancy, columns max-pooled by 4 as in bev.py."""
    grid = PolarGrid(BEVConfig(), projection.height)
    images = torch.from_numpy(
        np.stack([projection.project(read(s, "kitti")) for s in scans])
    )
    with torch.no_grad():
        out = grid(images).numpy()
    return out.reshape(*out.shape[:3], -1, 4).max(axis=-1)


def spectrum(heights: np.ndarray, rings: slice, kept: int = 8) -> np.ndarray:
    """(N, R, S) -> (N, features): |DFT| along the azimuth of the chosen rings, unit length."""
    v = np.abs(np.fft.fft(heights[:, rings], axis=2)[..., :kept]).reshape(
        len(heights), -1
    )
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)


def recall_at_1(
    queries: np.ndarray, database: np.ndarray, positions: np.ndarray, exclude: int
) -> float:
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=2)
    distances = 2.0 - 2.0 * queries @ database.T  # squared, of unit vectors
    frames = np.arange(len(positions))
    far = np.abs(frames[:, None] - frames[None]) > exclude
    counted = (far & (gaps < 5.0)).any(axis=1)
    top = np.where(far, distances, np.inf).argmin(axis=1)
    return float((gaps[frames, top] < 5.0)[counted].mean())


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--twin", type=Path, required=True)
    parser.add_argument(
        "--weather", type=Path, required=True, help="holds KIND_moderate/sequences"
    )
    parser.add_argument("--seq", default="00")
    parser.add_argument("--exclude", type=int, default=10)
    parser.add_argument(
        "--rings", default="0:20,4:15", help="ring ranges lo:hi for the spectrum"
    )
    parser.add_argument(
        "--frequencies", type=int, default=8, help="azimuth DFT bins kept"
    )
    args = parser.parse_args()
    projection = dataclasses.replace(Projection.preset("hdl64"), width=256)
    folder = args.twin / "sequences" / args.seq
    scans = sorted((folder / "velodyne").glob("*.bin"))
    positions = np.loadtxt(folder / "poses.txt").reshape(-1, 3, 4)[:, :, 3]
    clean = grids(scans, projection)
    weathered = {
        kind: grids([args.weather / f"{kind}_moderate" / "sequences" / args.seq / "velodyne" / s.name for s in scans], projection)
        for kind in WEATHERS
    }  # fmt: skip
    np.set_printoptions(precision=2, suppress=True, linewidth=200)
    for name, g in {"clean": clean, **weathered}.items():
        print(f"{name:5} height    {g[:, 0].mean(axis=(0, 2))}")
        print(f"{name:5} occupancy {g[:, 1].mean(axis=(0, 2))}")
    ranges = [slice(*map(int, r.split(":"))) for r in args.rings.split(",")]
    print("| rings | " + " | ".join(("clean", *WEATHERS)) + " |")
    for rings in ranges:
        database = spectrum(clean[:, 0], rings, args.frequencies)
        cells = [recall_at_1(spectrum(g[:, 0], rings, args.frequencies), database, positions, args.exclude)
                 for g in (clean, *weathered.values())]  # fmt: skip
        print(
            f"| {rings.start}-{rings.stop - 1} | "
            + " | ".join(f"{c:.3f}" for c in cells)
            + " |"
        )


if __name__ == "__main__":
    main()
