"""onnx/MODEL_CARD.md from what the graphs' own files say: the manifest (architecture,
projection, training config, last validation, threshold and its precision, parity) and the
checkpoint's history (epochs, wall time, precision), plus the held-out table when it exists.

    python -m itdnet_training.model_card --models=../onnx --checkpoint=RUNS/union/ckpt.pt \\
        [--results=../docs/results.md]

Nothing in the card is typed by hand but its fixed prose: re-exporting and re-running this
keeps the card true to the graphs.
"""

import argparse
import json
from pathlib import Path

import torch

from .export import epochs_of
from .models import LDR, LPR, LDRConfig, LPRConfig
from .train import epoch_kind

HELD_OUT = "## Held-out world (issue 13)"


def parameters(module: torch.nn.Module) -> str:
    return f"{sum(p.numel() for p in module.parameters()) / 1e6:.2f} M"


def held_out_section(results: Path | None) -> list[str]:
    """The held-out section of docs/results.md, its heading demoted, or a pointer."""
    if results is None or not results.exists():
        return ["Not measured yet: `scripts/heldout_twin.sh` writes it to docs/results.md."]
    lines = results.read_text().splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith(HELD_OUT)), None)
    if start is None:
        return ["Not measured yet: `scripts/heldout_twin.sh` writes it to docs/results.md."]
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
    return "\n".join(lines[start + 1 : end]).strip().splitlines()


def stage(training: dict, epochs: dict | None) -> str:
    """One training run: its mode, epochs per network and steps, and where they are known
    (`epochs_of`) its minutes and precision."""
    mode = training.get("mode", "?")
    if epochs is None:  # an export from before manifests kept them: the config's count
        given = bool(training.get("ldr_from"))
        kinds = [epoch_kind(mode, e, given) for e in range(training.get("epochs", 0))]
        epochs = {"ldr": kinds.count("ldr"), "lpr": kinds.count("lpr")}
    removal = " (a removal LDR)" if training.get("ldr_removal") else ""
    ran = (
        f"; {epochs['minutes']:.1f} minutes of epochs; precision {epochs['precision']}"
        " (chosen by measurement, `precision.py`)"
        if epochs.get("precision")
        else ""
    )
    count = epochs["ldr"] + epochs["lpr"]
    return (
        f"mode `{mode}`{removal}, {count} epochs ({epochs['ldr']} LDR, {epochs['lpr']} LPR)"
        f" x {training.get('steps', '?')} steps{ran}"
    )


def origins(start: dict, indent: str = "  ") -> list[str]:
    """The runs a run's weights started from (an export's `started_from`), each nested
    under the run it started."""
    lines = []
    for key, what in (
        ("graphs", "Its networks started from those of"),
        ("ldr", "Its LDR, frozen, is that of"),
    ):
        if key in start:
            source = start[key]
            run = (
                stage(source["training"], source.get("epochs"))
                if "training" in source
                else "`" + source["path"] + "`"
            )
            lines.append(f"{indent}- {what} a run of {run}.")
            lines += origins(source.get("started_from", {}), indent + "  ")
    return lines


def card(manifest: dict, history: list[dict], results: Path | None) -> str:
    training, validation = manifest["training"] or {}, manifest["validation"] or {}
    ldr = LDR(LDRConfig(**manifest["config"]["ldr"])) if "ldr" in manifest["config"] else None
    lpr = LPR(LPRConfig(**manifest["config"]["lpr"]))
    p = manifest["projection"]
    t, v = training.get, validation.get
    precision = manifest.get("match_precision")
    threshold = f"{manifest['match_threshold']:.4f}"
    calibration = (
        f"calibrated on the validation at {precision:.0%} precision (`match_precision`)"
        if precision
        else "given by hand (no precision stated)"
    )
    grid = (
        f" and a grid of {manifest['grid']['features']} features x {manifest['grid']['sectors']} sectors,"
        " compared over every shift to re-rank the descriptor's 100 nearest"
        if manifest.get("grid")
        else ""
    )
    distance = "the grids' Euclidean distance at their best shift" if grid else "Euclidean distance"
    lpr_parts = [
        part
        for part, on in [
            ("the paper's range-image branch (stem, transformer, MFT, WPN)", lpr.config.range),
            ("a bird's-eye branch (docs/training.md: a departure from the paper)", lpr.config.bev),
        ]
        if on
    ]
    lines = [
        "# Model card: the shipped ITDNet graphs",
        "",
        "Written by `python -m itdnet_training.model_card` from `manifest.json` and the training",
        "checkpoint: regenerate it after every export.",
        "",
        "## What they are",
        "",
        f"- Preset `{manifest['preset']}`. LDR (ITDNet-D, restoration): "
        + (f"{parameters(ldr)} parameters." if ldr else "none (a Direct export)."),
        f"- LPR (ITDNet-P, a {lpr.config.descriptor_size}-d L2-normalised descriptor{grid}, {parameters(lpr)}"
        f" parameters): {' and '.join(lpr_parts)}.",
        f"- Input: a scan of the {p['sensor']} geometry projected to 2 x {p['height']} x {p['width']}"
        f" (range / {p['r_max']:g} m, intensity), field of view {p['fov_up_deg']:g} to"
        f" {p['fov_down_deg']:g} degrees.",
        f"- Match: {distance} at most {threshold}, {calibration}.",
        "",
        "## Training",
        "",
        f"- A run of {stage(training, epochs_of(history))}.",
        *origins(manifest.get("started_from", {})),
        f"- LPR: batches of {t('batch')} places x 3 views, `{t('lpr_loss')}` loss over all pairs,"
        f" hard negatives {'on' if t('hard_negatives') else 'off'}, revisits beyond"
        f" {t('revisit_gap')} frames, positives within {t('pos_m')} m, negatives beyond"
        f" {t('neg_m')} m; AdamW {t('lr_lpr')} (LPR), {t('lr_ldr')} (LDR).",
        f"- Data: the synthetic kitti twin, sequences {t('train_sequences')}, under"
        f" {len((t('degraded') or '').split(','))} weather trees; validation {t('val_sequence')}.",
        "- Reproduce: `scripts/train_kitti_twin.sh` (docs/training.md).",
        "",
        "## Validation (the last epoch, Python evaluator)",
        "",
        "| R@1 | R@1% | F1max | participation ratio | queries counted |",
        "|---|---|---|---|---|",
        f"| {v('recall@1', 0):.3f} | {v('recall@1%', 0):.3f} | {v('f1max', 0):.3f}"
        f" | {v('participation_ratio', 0):.1f} | {v('queries_counted', 0)} |",
        "",
        "## Held-out world (`itdnet eval`)",
        "",
        *held_out_section(results),
        "",
        "## Limits",
        "",
        "- Trained on synthetic scans only: the twin's structure is what it learned. Check it on",
        "  your own scans (`itdnet eval`) before trusting it, and recalibrate the threshold there.",
        "- Trained on one sensor geometry (the projection above). Another sensor's scans are read",
        "  over its own vertical field, its rows' elevations given to the bird's-eye branch",
        '  (docs/results.md, "Other sensors", measures how well that holds on twins).',
        "- Scan Context (`descriptor=scancontext`) is the training-free alternative the service",
        "  also serves.",
        "",
        "## Retraining on real data",
        "",
        "The trainer reads any tree its dataset adapters know (`training/itdnet_training/datasets`:",
        "`kitti` for KITTI and Weather-KITTI, `boreas`, `apollo`); the precision is chosen on the",
        "machine (`--precision=auto`):",
        "",
        "    cd training",
        "    ../.venv/bin/python -m itdnet_training.train --clean=KITTI --degraded=WK/snow,WK/fog,WK/rain \\",
        "        --val_degraded=WK/snow --preset=bev --columns=256 --cache=../out/cache --workers=2",
        "    ../.venv/bin/python -m itdnet_training.export --checkpoint=out/train/ckpt.pt --out=../onnx",
        "    ../.venv/bin/python -m itdnet_training.model_card --checkpoint=out/train/ckpt.pt",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--models", type=Path, default=Path("../onnx"))
    parser.add_argument(
        "--checkpoint", type=Path, required=True, help="the run the graphs were exported from"
    )
    parser.add_argument("--results", type=Path, default=Path("../docs/results.md"))
    args = parser.parse_args()
    manifest = json.loads((args.models / "manifest.json").read_text())
    history = torch.load(args.checkpoint, map_location="cpu")["history"]
    (args.models / "MODEL_CARD.md").write_text(card(manifest, history, args.results))


if __name__ == "__main__":
    main()
