"""The shipped graphs in bf16 against f32 on OpenVINO: how far the descriptors move, and
how fast each graph runs (docs/models.md, "bf16 and the descriptor").

Run from the repository root: .venv/bin/python scripts/bf16_descriptors.py [MODELS]
It reads the real KITTI scans under ../shared/data/kitti and prints one line per figure.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch

sys.path.insert(0, "training")
from itdnet_training.models.bev import shift_similarity
from itdnet_training.projection import Projection

MODELS = Path(sys.argv[1] if len(sys.argv) > 1 else "onnx")
MANIFEST = json.loads((MODELS / "manifest.json").read_text())
PROJECTION = Projection(**MANIFEST["projection"])
ELEVATION = PROJECTION.row_elevations().astype(np.float32)
FEATURES, SECTORS = MANIFEST["grid"]["features"], MANIFEST["grid"]["sectors"]
KEY = MANIFEST["descriptor_size"] - FEATURES * SECTORS


def session(graph: str, precision: str) -> ort.InferenceSession:
    """`graph` on the CPU provider ("cpu") or on OpenVINO with this precision hint."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = 2
    if precision == "cpu":
        return ort.InferenceSession(
            str(MODELS / graph), options, providers=["CPUExecutionProvider"]
        )
    cpu = {
        "INFERENCE_PRECISION_HINT": precision,
        "INFERENCE_NUM_THREADS": "2",
        "ENABLE_CPU_PINNING": "NO",
    }
    config = {"device_type": "CPU", "load_config": json.dumps({"CPU": cpu})}
    return ort.InferenceSession(
        str(MODELS / graph), options, providers=[("OpenVINOExecutionProvider", config)]
    )


def grid_distance(a: np.ndarray, b: np.ndarray) -> float:
    """The service's re-ranking distance: the grids' at their best circular shift."""
    ga, gb = (
        torch.from_numpy(np.ascontiguousarray(x[KEY:].reshape(1, FEATURES, SECTORS)))
        for x in (a, b)
    )
    return float(np.sqrt(max(0.0, 2.0 - 2.0 * float(shift_similarity(ga, gb)[0, 0]))))


def median_ms(run, image: np.ndarray, runs: int = 40) -> float:
    for _ in range(5):
        run(image)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        run(image)
        times.append(1e3 * (time.perf_counter() - start))
    return float(np.median(times))


def main() -> None:
    scans = sorted(Path("../shared/data/kitti/sequences").glob("*/velodyne/*.bin"))
    images = np.stack(
        [PROJECTION.project(np.fromfile(s, np.float32).reshape(-1, 4)) for s in scans]
    )
    images = images.astype(np.float32)
    described = {}
    for precision in ["cpu", "f32", "bf16"]:
        ldr, lpr = session("ldr.onnx", precision), session("lpr.onnx", precision)
        graphs = {
            "ldr": lambda x, ldr=ldr: ldr.run(None, {"range_image": x})[0],
            "lpr": lambda x, lpr=lpr: lpr.run(
                None, {"range_image": x, "row_elevation": ELEVATION}
            )[0],
        }
        described[precision] = graphs
        for name, run in graphs.items():
            print(
                f"{precision} {name}: median {median_ms(run, images[:1]):.2f} ms (batch 1, 2 threads, 40 runs)"
            )
    exact = described["cpu"]
    # (the LDR's precision, or None for the scans as they came; the LPR's)
    for ldr, lpr in [
        (None, "f32"),
        (None, "bf16"),
        ("f32", "f32"),
        ("bf16", "bf16"),
        ("bf16", "f32"),
    ]:
        ours_in = images if ldr is None else described[ldr]["ldr"](images)
        theirs_in = images if ldr is None else exact["ldr"](images)
        ours, theirs = described[lpr]["lpr"](ours_in), exact["lpr"](theirs_in)
        distances = [grid_distance(a, b) for a, b in zip(ours, theirs, strict=True)]
        what = f"LPR {lpr}" if ldr is None else f"LDR {ldr} + LPR {lpr}"
        print(
            f"{what} against the CPU provider: grid distance {', '.join(f'{d:.3f}' for d in distances)}"
        )
    first, second = [i for i, s in enumerate(scans) if s.parts[-3] == "00"][:2]
    pair = exact["lpr"](images[[first, second]])
    print(
        f"{scans[first].name} against {scans[second].name} of 00 (CPU provider): {grid_distance(*pair):.3f}"
    )


if __name__ == "__main__":
    main()
