"""The training losses of ITDNet (paper section III): triplet (the paper's) or multi-similarity
(ours, the default: docs/training.md) for the LPR over all pairs of a batch, L_REC + lambda
L_LTD for the LDR, and lambda's schedule.

L_LTD runs a frozen LPR (the previous epoch's) on the restored and the clean scans: the
gradient reaches the LDR through the LPR's operations, never the LPR's weights. The caller
freezes it with `freeze`; `task_loss` refuses an LPR that is not frozen, because a
forgotten freeze would silently train the LPR on the LDR's objective.
"""

import torch
from torch import nn
from torch.nn import functional as F


def freeze(module: nn.Module) -> nn.Module:
    """No gradients for the module's weights, and evaluation mode (no dropout, ever)."""
    return module.requires_grad_(False).eval()


def _mean_over(loss: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor) -> torch.Tensor:
    """The mean of per-view losses over the views with both a positive and a negative; 0
    (still part of the graph, so a step can run) when no view has both."""
    rows = positive.any(dim=1) & negative.any(dim=1)
    return loss[rows].mean() if rows.any() else loss.sum() * 0.0


def triplet_loss(
    descriptors: torch.Tensor, positive: torch.Tensor, negative: torch.Tensor, margin: float = 0.5
) -> torch.Tensor:
    """Eq. 25 over a batch, mined as OverlapTransformer's lazy triplet: for every view, its
    farthest positive and nearest negative, [d(a, p) - d(a, n) + m]_+ on Euclidean distances,
    averaged over the views that have both. `positive`, `negative`: (V, V) bool masks."""
    d = torch.cdist(descriptors, descriptors)
    far = torch.where(positive, d, torch.zeros_like(d)).amax(dim=1)
    near = torch.where(negative, d, torch.full_like(d, 1e9)).amin(dim=1)
    return _mean_over(F.relu(far - near + margin), positive, negative)


def multi_similarity_loss(
    similarity: torch.Tensor,
    positive: torch.Tensor,
    negative: torch.Tensor,
    alpha: float = 2.0,
    beta: float = 50.0,
    base: float = 0.5,
    epsilon: float = 0.1,
) -> torch.Tensor:
    """Multi-similarity loss (Wang et al., CVPR 2019) on a batch's (V, V) similarities: the
    cosines of unit descriptors, or any similarity on their scale (`shift_similarity`).

    Every pair of the batch takes part, weighted by how hard it is: a negative counts when
    it is more similar than the view's least similar positive minus `epsilon`, a positive
    when it is less similar than the most similar negative plus `epsilon`; then
    1/alpha log(1 + sum exp(-alpha (s - base))) over kept positives plus
    1/beta log(1 + sum exp(beta (s - base))) over kept negatives, averaged over the views
    that have both. Unlike triplets of random negatives, no pair is too easy to count until
    it is farther than every confusable one.
    """
    s = similarity
    least_positive = torch.where(positive, s, torch.full_like(s, torch.inf)).amin(dim=1, keepdim=True)
    most_negative = torch.where(negative, s, torch.full_like(s, -torch.inf)).amax(dim=1, keepdim=True)
    kept_negative = negative & (s + epsilon > least_positive)
    kept_positive = positive & (s - epsilon < most_negative)
    zero = torch.zeros_like(s[:, :1])

    def soft(x: torch.Tensor, kept: torch.Tensor) -> torch.Tensor:  # log(1 + sum over kept exp(x))
        return torch.logsumexp(torch.cat([zero, torch.where(kept, x, torch.full_like(x, -torch.inf))], 1), 1)

    loss = soft(-alpha * (s - base), kept_positive) / alpha + soft(beta * (s - base), kept_negative) / beta
    return _mean_over(loss, positive, negative)


def reconstruction_loss(restored: torch.Tensor, clean: torch.Tensor) -> torch.Tensor:
    """Eq. 15: per pixel |d - d^| + |i - i^| (the channels' sum), averaged over pixels."""
    return (restored - clean).abs().sum(dim=1).mean()


def task_loss(
    lpr: nn.Module,
    restored: torch.Tensor,
    clean: torch.Tensor,
    kind: str = "kl",
    temperature: float = 1.0,
) -> torch.Tensor:
    """L_LTD, eqs. 16-17, with a frozen `lpr`: the clean scans' descriptors are the targets.

    "kl": KL(softmax(f(restored) / T) || softmax(f(clean) / T)), summed over the descriptor
    and averaged over the batch, in the paper's direction (the restored distribution first).
    T = 1 is the paper; descriptors are unit vectors, so their softmax is close to uniform
    and a smaller T sharpens the signal. "l2": the squared L2 distance between the two
    descriptors (the authors' code), averaged over the batch.
    """
    if any(p.requires_grad for p in lpr.parameters()):
        raise ValueError("L_LTD needs a frozen LPR: call losses.freeze(lpr) first")
    with torch.no_grad():
        target = lpr(clean)
    output = lpr(restored)
    if kind == "kl":
        log_p = F.log_softmax(output / temperature, dim=1)
        log_q = F.log_softmax(target / temperature, dim=1)
        return (log_p.exp() * (log_p - log_q)).sum(dim=1).mean()
    if kind == "l2":
        return (output - target).square().sum(dim=1).mean()
    raise ValueError(f"unknown L_LTD kind '{kind}': known kinds are kl, l2")


def task_weight(epoch: int, warmup_epochs: int = 30, warmup: float = 0.01, weight: float = 0.1) -> float:
    """lambda in L_LDR = L_REC + lambda L_LTD: `warmup` for the first `warmup_epochs` epochs
    (0-based, counted over all epochs, as the paper's 30 of 200), `weight` after: the early
    LPR's pseudo-labels are noisy."""
    return warmup if epoch < warmup_epochs else weight
