"""The fused descriptor's match threshold (`itdnet-sc`, src/descriptor/fused.rs), calibrated
on the training twin's validation scans at a stated precision and written into the graphs'
manifest (standard library and the `itdnet` binary only).

    .venv/bin/python scripts/calibrate_fusion.py [--models onnx] [--data data]

Runs `itdnet eval --descriptor itdnet-sc --mode union` on sequence 07 of the kitti twin under
each of the validation weathers (DATA/weather/test/{snow,fog,rain}_mixed, the scans the
LPR's own threshold is calibrated on, never the held-out world), takes in each the largest
top-1 distance at which the accepted matches are still `--precision` right, and writes the
smallest of them as `fusion_threshold` (with `fusion_precision`) into MODELS/manifest.json:
every validation weather keeps at least that precision.
"""

import argparse
import json
import subprocess
import tempfile
from pathlib import Path

ITDNET = Path("target/release/itdnet")
WEATHERS = ("snow", "fog", "rain")


def threshold_at_precision(sweep: list[dict], precision: float) -> float | None:
    """The largest threshold of an eval's sweep whose precision is at least `precision`."""
    kept = [p["threshold"] for p in sweep if p["precision"] >= precision]
    return max(kept) if kept else None


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--models", type=Path, default=Path("onnx"))
    parser.add_argument("--data", type=Path, default=Path("data"))
    parser.add_argument("--precision", type=float, default=0.95)
    parser.add_argument(
        "--exclude-recent",
        type=int,
        default=25,
        help="the training's validation exclusion",
    )
    args = parser.parse_args()
    thresholds = {}
    with tempfile.TemporaryDirectory() as out:
        for weather in WEATHERS:
            run = Path(out) / weather
            subprocess.run(
                [str(ITDNET), "eval", "--dataset", str(args.data / "kitti"),
                 "--weather-root", str(args.data / "weather" / "test" / f"{weather}_mixed"),
                 "--protocol", "kitti", "--seq", "07", "--weather", weather,
                 "--exclude-recent", str(args.exclude_recent), "--mode", "union",
                 "--descriptor", "itdnet-sc", "--models", str(args.models), "--out", str(run)],
                check=True, stdout=subprocess.DEVNULL,
            )  # fmt: skip
            place = json.loads((run / "results.json").read_text())["place"]
            thresholds[weather] = threshold_at_precision(place["sweep"], args.precision)
            print(f"{weather}: R@1 {place['recall@1']:.3f}, threshold at precision "
                  f"{args.precision}: {thresholds[weather]}")  # fmt: skip
    reached = [t for t in thresholds.values() if t is not None]
    if len(reached) < len(WEATHERS):
        raise SystemExit(
            f"precision {args.precision} was not reached under every weather: {thresholds}"
        )
    path = args.models / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["fusion_threshold"] = min(reached)
    manifest["fusion_precision"] = args.precision
    path.write_text(json.dumps(manifest, indent=2) + "\n")
    print(f"{path}: fusion_threshold {min(reached):.4f} at precision {args.precision}")


if __name__ == "__main__":
    main()
