"""Parameters and FLOPs of every preset's networks, and of the OverlapTransformer baseline;
with scans, how the descriptors of an untrained small LPR move under yaw.

    python -m itdnet_training.models.profile [--sensor=hdl64] [SCAN ...]
    python -m itdnet_training.models.profile --throughput [--columns=256]

`--throughput`: the LPR training step's speed, forward and backward in fp32 on 2 threads at
the batch one LPR step runs (16 places x 3 views), for the `small` LPR (the paper's range
branch) and the shipped `bev` one: images/s and achieved GFLOP/s (backward counted as twice
the forward), medians of timed steps after a warm-up (BENCHMARKS.md, "Training throughput").

FLOPs are torch.utils.flop_counter's count (matrix products, convolutions, attention; a
multiply-add is 2 FLOPs) for one scan of the sensor's size. The models run on the meta
device: shapes only, nothing is computed, so the paper preset is counted in a moment.

Yaw: the cosine between the descriptor of a scan's range image and that of the image
rolled by a number of columns (the same scan seen after the vehicle turned), for the small
preset's LPR and for OverlapTransformer, both freshly initialised (seed 0). Between two
different scans, for comparison: an untrained network finds everything rather similar.
"""

import argparse
import dataclasses
import statistics
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F
from torch.utils.flop_counter import FlopCounterMode

from .. import points
from ..projection import PRESETS as SENSORS
from ..projection import Projection
from . import LDR, LPR, PRESETS, LPRConfig, OTConfig, OverlapTransformer
from .bev import shift_similarity


def parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def flops(model: nn.Module, height: int, width: int) -> int:
    """FLOPs of one forward pass at batch 1, counted on the meta device."""
    model = model.to("meta")
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(torch.zeros(1, 2, height, width, device="meta"))
    return counter.get_total_flops()


def table(projection: Projection) -> list[tuple[str, str, int, int]]:
    """(preset, network, parameters, FLOPs) for every preset's LDR and LPR, and OT."""
    h, w = projection.height, projection.width
    with torch.device("meta"):
        models = [
            (name, net, build(config))
            for name, p in PRESETS.items()
            for net, build, config in (
                ("LDR", LDR, p.ldr),
                ("LPR", LPR, dataclasses.replace(p.lpr, height=h)),
            )
        ]
        models += [("baseline", "OverlapTransformer", OverlapTransformer(OTConfig(height=h)))]
    return [(name, net, parameters(m), flops(m, h, w)) for name, net, m in models]


SHIFTS = (1, 2, 4, 8, 16, 32, 64, 128, 256, 512)
"""Column rolls the yaw table measures (of 1024 columns, 1 column = 0.35 degrees)."""


def yaw_cosines(model: nn.Module, images: torch.Tensor, shifts=SHIFTS) -> torch.Tensor:
    """(len(shifts), N): cosine between each image's descriptor and its rolled copy's."""
    with torch.no_grad():
        d = F.normalize(model.eval()(images), dim=1)
        return torch.stack([(F.normalize(model(images.roll(s, dims=3)), dim=1) * d).sum(1) for s in shifts])


def yaw_table(projection: Projection, scans: list[Path]) -> list[str]:
    """Markdown rows: per network, the range over the scans of 1 - cosine per shift, and
    between different scans (an untrained network's descriptors are all alike, so only
    the ratio of the two says how much yaw moves a descriptor)."""
    images = torch.from_numpy(np.stack([projection.project(points.read(scan)) for scan in scans]))
    torch.manual_seed(0)
    models = {"small LPR": LPR(PRESETS["small"].lpr), "OverlapTransformer": OverlapTransformer(OTConfig())}
    header = " | ".join(f"{s} ({s * 360 / projection.width:.1f} deg)" for s in SHIFTS)
    rows = [f"| network | {header} | two different scans |", f"|---|{'---|' * (len(SHIFTS) + 1)}"]
    for name, model in models.items():
        cells = " | ".join(f"{1 - c.max():.1e}-{1 - c.min():.1e}" for c in yaw_cosines(model, images))
        with torch.no_grad():
            d = F.normalize(model(images), dim=1)
        others = (d @ d.T)[~torch.eye(len(scans), dtype=torch.bool)]
        rows.append(f"| {name} | {cells} | {1 - others.max():.1e}-{1 - others.min():.1e} |")
    return rows


def throughput(config: LPRConfig, width: int, batch: int = 48, steps: int = 5) -> tuple[float, float]:
    """(images/s, achieved GFLOP/s) of an LPR's training step in fp32: forward, the loss over
    the batch's pairs (the grid's over every shift, where it has one), backward."""
    forward = flops(LPR(config), config.height, width)
    model = LPR(config)
    images = torch.rand(batch, 2, config.height, width)
    times = []
    for _ in range(steps + 1):
        started = time.perf_counter()
        descriptors, grid = model(images, grid=True)
        loss = (descriptors @ descriptors.T).sum()
        if grid is not None:
            loss = loss + shift_similarity(grid, grid).sum()
        loss.backward()
        times.append(time.perf_counter() - started)
    seconds = statistics.median(times[1:])
    return batch / seconds, 3 * forward * batch / seconds / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--sensor", default="hdl64", choices=list(SENSORS), help="image size from this projection"
    )
    parser.add_argument("scans", nargs="*", type=Path, help="scans for the yaw table (KITTI .bin, PCD, ...)")
    parser.add_argument("--throughput", action="store_true", help="time the LPR training step instead")
    parser.add_argument("--columns", type=int, default=256, help="image columns for --throughput")
    args = parser.parse_args()
    projection = Projection.preset(args.sensor)
    if args.throughput:
        torch.set_num_threads(2)
        print(
            f"| LPR (preset) | images/s | achieved GFLOP/s ({projection.height} x {args.columns}, batch 48) |"
        )
        print("|---|---|---|")
        bev = PRESETS["bev"].lpr
        without_grid = dataclasses.replace(bev, bev_config=dataclasses.replace(bev.bev_config, grid=0))
        configs = {"small": PRESETS["small"].lpr, "bev without its grid": without_grid, "bev": bev}
        for name, config in configs.items():
            rate, gflops = throughput(dataclasses.replace(config, height=projection.height), args.columns)
            print(f"| {name} | {rate:.1f} | {gflops:.1f} |")
        return
    print(f"| preset | network | parameters (M) | GFLOP per {projection.height} x {projection.width} scan |")
    print("|---|---|---|---|")
    for name, net, params, count in table(projection):
        print(f"| {name} | {net} | {params / 1e6:.3f} | {count / 1e9:.2f} |")
    if args.scans:
        print("\n1 - cosine to the descriptor of the image rolled by N columns (min-max over the scans):\n")
        print("\n".join(yaw_table(projection, args.scans)))


if __name__ == "__main__":
    main()
