"""The Python evaluator: trained checkpoints on held-out sequences, the paper's protocol.

    python -m itdnet_training.evaluate --clean=DIR --weather=DIR --sequences=00,07 \\
        --kinds=snow,fog,rain runs/union/ckpt.pt runs/direct/ckpt.pt

`--weather` is the output root of `itdnet weather-twin` (its `test/KIND_mixed` trees). Each
checkpoint is evaluated exactly as its training validated (train.evaluate, its projection):
database = the clean scans of a sequence, queries = the same frames under a weather,
restored by the checkpoint's LDR when it has one. Prints one JSON object per checkpoint,
sequence and weather, and a Markdown table of R@1 / R@1% at the end. The service's numbers
come from `itdnet eval` in Rust, which reads the exported graphs instead.
"""

import argparse
import dataclasses
import json
from pathlib import Path

import torch

from .data import ImageCache, Split
from .datasets import open_sequence
from .train import evaluate, load_checkpoint, projection_of


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("checkpoints", nargs="+", type=Path, help="train.py checkpoints (ckpt.pt)")
    parser.add_argument("--clean", required=True, help="the clean dataset root (KITTI layout)")
    parser.add_argument("--weather", required=True, type=Path, help="the weather twin's output root")
    parser.add_argument("--sequences", default="00,07", help="held-out sequences")
    parser.add_argument("--kinds", default="snow,fog,rain", help="weathers")
    parser.add_argument(
        "--trees",
        default="test/{kind}_mixed",
        help="a weather's tree under --weather ({kind}_moderate for `itdnet weather --severity moderate`)",
    )
    parser.add_argument("--cache", default="", help="range-image cache folder (train.py's --cache)")
    parser.add_argument(
        "--exclude_recent",
        type=int,
        help="frames a query may not match (default: the checkpoint's, 50); a twin rendered at "
        "--stride S keeps every S-th frame, so the protocol's 50 frames are ceil(50 / S) of its",
    )
    args = parser.parse_args()
    torch.set_num_threads(2)
    rows = []
    for checkpoint in args.checkpoints:
        ldr, lpr, config = load_checkpoint(checkpoint)
        images = ImageCache(projection_of(config), args.cache)
        for sequence in args.sequences.split(","):
            for kind in args.kinds.split(","):
                degraded = args.weather / args.trees.format(kind=kind)
                split = Split(
                    open_sequence(config.dataset, args.clean, sequence),
                    open_sequence(config.dataset, degraded, sequence),
                    images,
                )
                models = [m.eval() if m is not None else None for m in (ldr, lpr)]
                protocol = dataclasses.replace(config, device="cpu")
                if args.exclude_recent is not None:
                    protocol = dataclasses.replace(protocol, exclude_recent=args.exclude_recent)
                result = evaluate(*models, split, protocol)
                result.pop("recall_curve")
                row = {
                    "checkpoint": str(checkpoint),
                    "mode": config.mode,
                    "sequence": sequence,
                    "weather": kind,
                }
                rows.append(row | result)
                print(json.dumps(rows[-1]), flush=True)
    print(
        "\n| checkpoint | mode | sequence | weather | R@1 | R@1% | queries |\n|---|---|---|---|---|---|---|"
    )
    for r in rows:
        print(
            f"| {r['checkpoint']} | {r['mode']} | {r['sequence']} | {r['weather']} | "
            f"{r['recall@1']:.3f} | {r['recall@1%']:.3f} | {r['queries_counted']} |"
        )


if __name__ == "__main__":
    main()
