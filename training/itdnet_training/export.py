"""Export the LDR and LPR to ONNX for the service, with the manifest that is their contract.

    python -m itdnet_training.export --preset=small --out=onnx --threshold=1.0

writes `ldr.onnx`, `lpr.onnx` (dynamic batch) and `manifest.json` to `--out`: the projection
spec, tensor names and shapes, the descriptor size, the match threshold (a query matches
when its top-1 Euclidean descriptor distance is at most it), the sha256 of each graph, the
preset and its configuration, and the parity check: ONNX Runtime against PyTorch on a
batch of two random scans, descriptor max abs error at most 1e-4 (also through both graphs
in turn), or no manifest. It then prints ONNX Runtime's latency per graph at batch 1 on the
CPU provider and, when it registers, the OpenVINO provider (fp32 and bf16).

    python -m itdnet_training.export --checkpoint=out/train/ckpt.pt --out=onnx

exports a trained pair (its architecture, projection, training config, epochs and last
validation metrics go into the manifest, and for a run that started from trained weights,
`--graphs_from` or `--ldr_from`, what those were: `started_from`); its match threshold is
the one at which the last validation's accepted top-1 matches were right 95 % of the time
(`match_precision` in the manifest says so; where none was, the F1max threshold, with no
precision stated) unless `--threshold` says otherwise (the manifest then states no precision
either).

    python -m itdnet_training.export --graphs_from=../onnx --out=/tmp/reexport

exports an export's networks again, by the weights its graphs hold (after a change to what
the graphs take or give), into another folder (copy its files over the old ones once it is
written), keeping its manifest's projection, training config, validation, match threshold,
fusion threshold and their precisions, and where its weights started from. Without a
checkpoint or graphs the weights are a seeded initialisation, which is enough for the
graphs' structure and latency.
"""

import argparse
import contextlib
import dataclasses
import hashlib
import io
import json
import statistics
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from onnx_ir.passes.common import DeduplicateHashedInitializersPass
from torch import nn

from .models import LDR, LPR, PRESETS, LDRConfig
from .projection import PRESETS as SENSORS
from .projection import Projection
from .train import (
    LPR_MODELS,
    ConfigError,
    TrainConfig,
    load_checkpoint,
    load_graphs,
    load_weights,
    lpr_config_of,
    projection_of,
)

INPUT = "range_image"
# The LPR's second input where it has a bird's-eye branch: the (H,) elevations in radians of
# the image's rows, which the service fills from the scan's projection (another sensor's rows
# span another vertical field than the training sensor's).
ELEVATION = "row_elevation"
OUTPUTS = {"ldr": "restored", "lpr": "descriptor"}
DESCRIPTOR_TOLERANCE = 1e-4
MANIFEST_FORMAT = 1

# The provider options of each latency run; the bf16 one is the DESIGN.md configuration.
PROVIDERS = {
    "cpu": ("CPUExecutionProvider", {}),
    "openvino": ("OpenVINOExecutionProvider", {"device_type": "CPU"}),
    "openvino-bf16": (
        "OpenVINOExecutionProvider",
        {
            "device_type": "CPU",
            "load_config": json.dumps(
                {"CPU": {"INFERENCE_PRECISION_HINT": "bf16", "INFERENCE_NUM_THREADS": "2"}}
            ),
        },
    ),
}


class ExportError(RuntimeError):
    """The graphs cannot be exported: ONNX Runtime disagreed with PyTorch beyond the
    tolerance, or the networks do not fit the projection."""


def takes_elevation(model: nn.Module) -> bool:
    """Whether a graph of `model` takes the rows' elevations (`ELEVATION`)."""
    return isinstance(model, Served) and model.lpr_has_bev


def export_graph(
    model: nn.Module, example: torch.Tensor, elevation: torch.Tensor, path: Path, output: str
) -> None:
    """One graph, batch dimension dynamic, weights inside the file (no external data); an
    LPR with a bird's-eye branch takes `elevation`'s (H,) tensor as its second input.

    Identical constants are stored once: every FFT mixer of a level holds the same DFT
    matrices, which would otherwise more than double the paper preset's file.
    """
    batch = torch.export.Dim("batch", min=1, max=1024)
    args, names, shapes = (example,), [INPUT], {"image": {0: batch}}
    if takes_elevation(model):
        args, names, shapes = (example, elevation), [INPUT, ELEVATION], {**shapes, "row_elevation": None}
    # The exporter prints progress lines; the caller reports what matters.
    with contextlib.redirect_stdout(io.StringIO()):
        program = torch.onnx.export(
            model, args, input_names=names, output_names=[output], dynamic_shapes=shapes, dynamo=True
        )
    DeduplicateHashedInitializersPass()(program.model)
    program.save(str(path), external_data=False)


def session(path: Path, provider: str = "cpu", threads: int = 2) -> ort.InferenceSession:
    """An ONNX Runtime session on `threads` intra-op threads with a `PROVIDERS` entry."""
    name, options = PROVIDERS[provider]
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), so, providers=[name], provider_options=[options])


def run(sess: ort.InferenceSession, x: np.ndarray, elevation: np.ndarray) -> np.ndarray:
    """The graph's output for images `x`, with the rows' `elevation` where it takes them."""
    feeds = {INPUT: x}
    if any(i.name == ELEVATION for i in sess.get_inputs()):
        feeds[ELEVATION] = elevation
    return sess.run(None, feeds)[0]


def check_parity(
    ldr: nn.Module | None,
    lpr: "Served",
    paths: dict[str, Path],
    images: torch.Tensor,
    elevation: torch.Tensor,
) -> dict:
    """Max abs errors of ONNX Runtime (CPU provider) against PyTorch, per graph and through
    both; raises ExportError if a descriptor is off by more than DESCRIPTOR_TOLERANCE."""
    lpr_sess, rows = session(paths["lpr"]), elevation.numpy()
    if ldr is None:
        with torch.no_grad():
            descriptor = lpr(images, elevation)
        errors = {"descriptor": float(np.abs(run(lpr_sess, images.numpy(), rows) - descriptor.numpy()).max())}
    else:
        with torch.no_grad():
            restored = ldr(images)
            descriptor = lpr(restored, elevation)
        ort_restored = run(session(paths["ldr"]), images.numpy(), rows)
        errors = {
            "restored": float(np.abs(ort_restored - restored.numpy()).max()),
            "descriptor": float(np.abs(run(lpr_sess, restored.numpy(), rows) - descriptor.numpy()).max()),
            "descriptor_through_both": float(
                np.abs(run(lpr_sess, ort_restored, rows) - descriptor.numpy()).max()
            ),
        }
    worst = max(v for k, v in errors.items() if k.startswith("descriptor"))
    if worst > DESCRIPTOR_TOLERANCE:
        raise ExportError(
            f"ONNX Runtime's descriptors differ from PyTorch's by {worst:.2e} > {DESCRIPTOR_TOLERANCE}"
        )
    return errors


def latency(
    path: Path, image: np.ndarray, elevation: np.ndarray, provider: str, runs: int = 50, threads: int = 2
) -> dict:
    """Wall-clock milliseconds of one run at `image`'s batch: median and minimum, after
    warm-up, with the provider that actually ran (ONNX Runtime falls back to the CPU one
    silently when a provider fails to register)."""
    sess = session(path, provider, threads)
    for _ in range(5):
        output = run(sess, image, elevation)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        run(sess, image, elevation)
        times.append((time.perf_counter() - start) * 1e3)
    return {
        "provider": sess.get_providers()[0],
        "median_ms": statistics.median(times),
        "min_ms": min(times),
        "output": output,
    }


class Served(nn.Module):
    """The LPR as the service runs it: one row per image, the descriptor followed, where the
    LPR has a bird's-eye grid, by the grid (features x sectors, row-major), which the
    service compares over shifts to re-rank its shortlist (the manifest's "grid"). An LPR
    with a bird's-eye branch also takes the rows' elevations (`ELEVATION`)."""

    def __init__(self, lpr: nn.Module) -> None:
        super().__init__()
        self.lpr = lpr
        self.lpr_has_bev = getattr(lpr, "bev", None) is not None

    def forward(self, image: torch.Tensor, row_elevation: torch.Tensor | None = None) -> torch.Tensor:
        if self.lpr_has_bev:
            descriptor, grid = self.lpr(image, grid=True, elevation=row_elevation)
        else:
            descriptor, grid = self.lpr(image, grid=True)
        return descriptor if grid is None else torch.cat([descriptor, grid.flatten(1)], dim=1)


def graphs_of(ldr: nn.Module | None, lpr: nn.Module) -> dict[str, nn.Module]:
    """The graphs an export writes, by name, as they run (the LPR `Served`): no LDR from a
    direct-mode run."""
    return {"ldr": ldr, "lpr": Served(lpr)} if ldr is not None else {"lpr": Served(lpr)}


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def export(
    ldr: LDR | None,
    lpr: nn.Module,
    out: Path,
    projection: Projection,
    threshold: float,
    preset_name: str,
    training: dict | None = None,
    validation: dict | None = None,
    precision: float | None = None,
    kept: dict | None = None,
) -> dict:
    """Writes the graphs and the manifest to `out` and returns the manifest; its "parity"
    holds ONNX Runtime's max abs errors against PyTorch, "training" the training config,
    "validation" the metrics of the last validation, "match_precision" the precision the
    threshold was calibrated at (None when it was given), and `kept`'s entries as they are.
    Without an LDR (a direct-mode run) only the LPR graph is written, and the manifest names
    no "ldr" graph."""
    bev = getattr(lpr, "bev", None)
    field = (projection.fov_up_deg, projection.fov_down_deg, projection.r_max)
    if bev is not None and (bev.config.fov_up_deg, bev.config.fov_down_deg, bev.config.r_max) != field:
        # It was trained reading its rows at its own field's elevations: served at the
        # projection's, every height would differ from what it learned.
        raise ExportError(
            f"the LPR's bird's-eye branch was trained on the field {bev.config.fov_up_deg} to "
            f"{bev.config.fov_down_deg} deg, r_max {bev.config.r_max} m; the projection's is "
            f"{field[0]} to {field[1]} deg, r_max {field[2]} m: train it on this projection "
            "(train.py --sensor, or --graphs_from to start from these weights)"
        )
    models = graphs_of(ldr, lpr)
    for model in models.values():
        model.eval()
    h, w = projection.height, projection.width
    out.mkdir(parents=True, exist_ok=True)
    # No manifest unless these graphs pass the parity check.
    (out / "manifest.json").unlink(missing_ok=True)
    # Batch 2 in the examples: a batch of 1 would let the exporter specialise on it.
    images = torch.rand(2, 2, h, w, generator=torch.Generator().manual_seed(0))
    elevation = torch.from_numpy(projection.row_elevations())
    paths = {name: out / f"{name}.onnx" for name in models}
    (out / "ldr.onnx").unlink(missing_ok=True)  # no stale LDR beside an LPR-only export
    for name, model in models.items():
        export_graph(model, images, elevation, paths[name], OUTPUTS[name])
    with torch.no_grad():
        _, grid = lpr(images, grid=True)
    size = lpr.config.descriptor_size
    served_size = size + (0 if grid is None else grid[0].numel())
    shapes = {"ldr": ["batch", 2, h, w], "lpr": ["batch", served_size]}
    rows = {"row_elevation": {"name": ELEVATION, "shape": [h], "dtype": "float32"}}
    manifest = {
        "format": MANIFEST_FORMAT,
        "preset": preset_name,
        "projection": dataclasses.asdict(projection),
        "graphs": {
            name: {
                "file": paths[name].name,
                "sha256": sha256(paths[name]),
                "input": {"name": INPUT, "shape": ["batch", 2, h, w], "dtype": "float32"},
                "output": {"name": OUTPUTS[name], "shape": shapes[name], "dtype": "float32"},
                **(rows if takes_elevation(model) else {}),
            }
            for name, model in models.items()
        },
        # The service's row: the descriptor, then the grid where there is one.
        "descriptor_size": served_size,
        "grid": None if grid is None else {"features": grid.shape[1], "sectors": grid.shape[2]},
        "distance": "euclidean",
        "match_threshold": threshold,
        "match_precision": precision,
        "config": {n: dataclasses.asdict(m.config) for n, m in (("ldr", ldr), ("lpr", lpr)) if m is not None},
        "training": training,
        "validation": validation,
        "parity": check_parity(ldr, models["lpr"], paths, images, elevation),
        **(kept or {}),
    }
    text = json.dumps(manifest, indent=2, allow_nan=False) + "\n"
    (out / "manifest.json").write_text(text)
    return json.loads(text)  # what the service reads: lists where the configs hold tuples


def benchmark(ldr: LDR | None, lpr: nn.Module, out: Path, projection: Projection, runs: int = 50) -> dict:
    """ONNX Runtime latency of each exported graph in `out` at batch 1, on every provider of
    `PROVIDERS`, with each one's max abs error against PyTorch."""
    image = torch.rand(1, 2, projection.height, projection.width, generator=torch.Generator().manual_seed(1))
    elevation = torch.from_numpy(projection.row_elevations())
    models = graphs_of(ldr, lpr)
    with torch.no_grad():
        reference = {
            name: (model(image, elevation) if takes_elevation(model) else model(image)).numpy()
            for name, model in models.items()
        }
    report = {}
    for name in models:
        for provider in PROVIDERS:
            measured = latency(out / f"{name}.onnx", image.numpy(), elevation.numpy(), provider, runs)
            measured["max_abs_error"] = float(np.abs(measured.pop("output") - reference[name]).max())
            report[f"{name}/{provider}"] = measured
    return report


def last_validation(history: list[dict]) -> dict:
    """The scalar metrics of a run's last validated epoch ({} without one)."""
    validated = [r for r in history if "recall@1" in r]
    if not validated:
        return {}
    # None for a non-finite value (no threshold gave a true positive): the manifest is strict JSON.
    scalars = {k: v for k, v in validated[-1].items() if isinstance(v, int | float)}
    return {k: v if np.isfinite(v) else None for k, v in scalars.items()}


def epochs_of(history: list[dict]) -> dict:
    """A run's epochs as its manifest keeps them: how many trained each network, their
    minutes, and the precision they ran at."""
    kinds = [r["trained"] for r in history]
    return {
        "ldr": kinds.count("ldr"),
        "lpr": kinds.count("lpr"),
        "minutes": round(sum(r.get("seconds", 0.0) for r in history) / 60, 1),
        "precision": history[-1].get("precision", "fp32") if history else None,
    }


def started_from(training: dict, seen: frozenset[Path] = frozenset()) -> dict:
    """Where a run's weights came from, as its manifest keeps it ({} for a run from a seed):
    the export its networks were read from (`graphs_from`: that manifest's training, epochs
    and start) and the run whose LDR it was given (`ldr_from`: its config, epochs and start).
    A stage whose folder or checkpoint is gone, or that `seen` already holds (a loop of
    checkpoints trained from each other), is named by its path alone."""
    start = {}
    graphs, given = Path(training.get("graphs_from") or ""), Path(training.get("ldr_from") or "")
    if training.get("graphs_from"):
        source = (
            json.loads((graphs / "manifest.json").read_text()) if (graphs / "manifest.json").exists() else {}
        )
        start["graphs"] = {"path": str(graphs)}
        start["graphs"].update(
            {k: source[k] for k in ("training", "epochs", "started_from") if source.get(k)}
        )
    if training.get("ldr_from"):
        start["ldr"] = {"path": str(given)}
        if given.exists() and given.resolve() not in seen:
            run = torch.load(given, map_location="cpu", mmap=True)
            stage = {"training": run["config"], "epochs": epochs_of(run["history"])}
            if own := started_from(run["config"], seen | {given.resolve()}):
                stage["started_from"] = own
            start["ldr"].update(stage)
    return start


def load_export(folder: Path) -> tuple[LDR | None, nn.Module, dict]:
    """The networks of an export (no LDR from a direct-mode run), their weights read from its
    graphs by name, and its manifest."""
    configs, weights = load_graphs(folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    model, model_config = LPR_MODELS[(manifest.get("training") or {}).get("lpr_model", "itdnet")]
    lpr = model(model_config(**configs["lpr"]))
    load_weights(lpr, weights["lpr"], f"--graphs_from={folder}")
    ldr = None
    if "ldr" in weights:
        ldr = LDR(LDRConfig(**configs["ldr"]))
        load_weights(ldr, weights["ldr"], f"--graphs_from={folder}")
    return ldr, lpr, manifest


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--checkpoint", type=Path, help="a training checkpoint (train.py's ckpt.pt)")
    parser.add_argument("--graphs_from", type=Path, help="an export folder whose networks to export again")
    parser.add_argument(
        "--preset", default="small", choices=list(PRESETS), help="model preset, without checkpoint"
    )
    parser.add_argument(
        "--sensor", default="hdl64", choices=list(SENSORS), help="projection, without checkpoint"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the weights, without checkpoint")
    parser.add_argument(
        "--columns", type=int, default=0, help="image columns, without checkpoint (0: the sensor's)"
    )
    parser.add_argument("--out", type=Path, default=Path("onnx"), help="folder for the graphs and manifest")
    parser.add_argument(
        "--threshold",
        type=float,
        help="match threshold on the descriptor distance (default: the checkpoint's validation "
        "threshold at 95 %% precision)",
    )
    parser.add_argument("--runs", type=int, default=50, help="timed runs per graph and provider")
    args = parser.parse_args()
    kept = None  # what a re-export keeps of its source manifest as it is
    if args.checkpoint:
        ldr, lpr, config = load_checkpoint(args.checkpoint)
        projection, name, training = projection_of(config), config.preset, dataclasses.asdict(config)
        history = torch.load(args.checkpoint, map_location="cpu", mmap=True)["history"]
        validation = last_validation(history)
        kept = {"epochs": epochs_of(history)}
        if start := started_from(training):
            kept["started_from"] = start
        if args.threshold is not None:
            threshold, precision = args.threshold, None
        elif validation.get("threshold_at_precision") is not None:
            threshold, precision = validation["threshold_at_precision"], validation["match_precision"]
        else:
            # Too few right matches to reach the precision: the F1max threshold, stating none.
            threshold, precision = validation.get("threshold"), None
            print(f"{args.checkpoint}: no validation threshold reaches the match precision: using F1max's")
        if threshold is None or not np.isfinite(threshold):
            raise SystemExit(
                f"{args.checkpoint}: no validation threshold to calibrate from: give --threshold"
            )
    elif args.graphs_from:
        if args.out.resolve() == args.graphs_from.resolve():
            # The graphs are rewritten before their parity check: a failed check would
            # leave neither the old export nor a new one.
            raise SystemExit("export: --out must be another folder than --graphs_from (copy it over after)")
        try:
            ldr, lpr, manifest = load_export(args.graphs_from)
        except ConfigError as e:
            raise SystemExit(f"export: {e}") from None
        projection, name = Projection(**manifest["projection"]), manifest["preset"]
        training, validation = manifest.get("training"), manifest.get("validation")
        threshold, precision = manifest["match_threshold"], manifest.get("match_precision")
        if args.threshold is not None:
            threshold, precision = args.threshold, None
        kept = {
            k: manifest[k]
            for k in ("fusion_threshold", "fusion_precision", "epochs", "started_from")
            if k in manifest
        }
    else:
        if args.threshold is None:
            raise SystemExit("--threshold is needed without a checkpoint (nothing to calibrate it on)")
        threshold, validation, precision = args.threshold, None, None
        projection = Projection.preset(args.sensor)
        projection = dataclasses.replace(projection, width=args.columns or projection.width)
        name, training = args.preset, None
        torch.manual_seed(args.seed)
        chosen = PRESETS[args.preset]
        ldr, lpr = LDR(chosen.ldr), LPR(lpr_config_of(TrainConfig(preset=args.preset), projection))
    manifest = export(ldr, lpr, args.out, projection, threshold, name, training, validation, precision, kept)
    latency_report = benchmark(ldr, lpr, args.out, projection, args.runs)
    print(json.dumps({"parity": manifest["parity"], "latency": latency_report}, indent=2))


if __name__ == "__main__":
    main()
