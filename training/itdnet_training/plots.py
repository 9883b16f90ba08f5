"""Training curves as PNG: what a person looks at to see whether a run is learning."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

RECALLS = ("recall@1", "recall@5", "recall@1%", "f1max")


def training_curves(history: list[dict], path: Path) -> None:
    """Loss per epoch (one line per trained module) beside the validation metrics."""
    figure, (losses, recalls) = plt.subplots(1, 2, figsize=(11, 4))
    for module in ("ldr", "lpr"):
        records = [r for r in history if r["trained"] == module]
        if records:
            losses.plot([r["epoch"] for r in records], [r["loss"] for r in records], "o-", label=module)
    losses.set(xlabel="epoch", ylabel="training loss", title="loss of the module trained that epoch")
    losses.legend()
    for key in RECALLS:
        records = [r for r in history if key in r]
        if records:
            recalls.plot([r["epoch"] for r in records], [r[key] for r in records], "o-", label=key)
    recalls.set(xlabel="epoch", ylim=(0, 1.02), title="validation")
    recalls.legend(loc="lower right")
    for axes in (losses, recalls):
        axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)
