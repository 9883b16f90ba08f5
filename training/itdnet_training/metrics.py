"""Validation metrics with the protocols of `../shared/reference/ITDNET.md` ("Evaluation").

Place recognition: every query descriptor is searched among the database descriptors it may
match (`eligible`: in one sequence only frames more than `exclude_recent` earlier; across
runs, all), by Euclidean distance, ties going to the lower database index. A query
*counts* when one of its eligible frames lies within the radius (a true match).

With grids (an LPR whose bird's-eye branch emits one, `BEVConfig.grid`), the descriptors'
SHORTLIST nearest are re-ranked by the grids' distance at their best circular shift, as the
service ranks them.

- R@N: share of counted queries with a true match among their N nearest.
- R@1%: R@N with N = ceil(1 % of the database size).
- F1max: the best F1 over thresholds on the top-1 distance, with OverlapTransformer's rules
  over all searched queries: accepted (distance <= threshold) and correct is a TP, accepted
  and wrong a FP, rejected while a true match exists a FN. The paper does not define its F1;
  this is what we report, and say so.

Restoration: SSIM between restored and clean images, and FSS, the mean cosine between the
descriptors of restored and clean scans.

The Rust evaluator implements the same definitions; its numbers must equal these.
"""

import math

import numpy as np
import torch
from torch.nn import functional as F

from .models.bev import shift_similarity

SHORTLIST = 100  # the descriptor's nearest a grid re-ranks (the service's, src/descriptor/fused.rs)


def protocol(
    query_positions: np.ndarray,
    database_positions: np.ndarray,
    radius: float,
    exclude_recent: int | None = None,
    frames: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(eligible, truth), both (Q, M) bool, from positions (Q, 3) and (M, 3).

    `exclude_recent` set: queries and database are the same frames of one sequence (the
    KITTI protocol, 50), and query i may match only frames j < i - exclude_recent, counted in
    frame numbers (`frames`; by default 0, 1, ...; a strided extract skips some).
    `truth` = eligible and within `radius` metres (inclusive, as `pose.positives`).
    """
    q, m = len(query_positions), len(database_positions)
    eligible = np.ones((q, m), dtype=bool)
    if exclude_recent is not None:
        if q != m:
            raise ValueError(
                "exclude_recent is for queries and database of one sequence: their lengths differ"
            )
        frames = np.arange(m) if frames is None else np.asarray(frames)
        eligible = frames[None, :] < frames[:, None] - exclude_recent
    gaps = np.linalg.norm(query_positions[:, None, :] - database_positions[None, :, :], axis=2)
    return eligible, eligible & (gaps <= radius)


def rank(
    queries: np.ndarray, database: np.ndarray, eligible: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest eligible database entries of every query: (indices, distances), (Q, k);
    past a query's eligible entries, index -1 and distance inf."""
    q = np.asarray(queries, dtype=np.float64)
    d = np.asarray(database, dtype=np.float64)
    squared = (q * q).sum(1)[:, None] + (d * d).sum(1)[None, :] - 2.0 * q @ d.T
    distances = np.where(eligible, np.sqrt(np.maximum(squared, 0.0)), np.inf)
    # A database smaller than k: pad with ineligible columns.
    distances = np.pad(distances, ((0, 0), (0, max(k - len(d), 0))), constant_values=np.inf)
    order = np.argsort(distances, axis=1, kind="stable")[:, :k]
    nearest = np.take_along_axis(distances, order, axis=1)
    return np.where(np.isfinite(nearest), order, -1), nearest


def reranked(
    indices: np.ndarray, query_grids: np.ndarray, database_grids: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray]:
    """A shortlist (Q, n) of database indices (-1 past the eligible ones) re-ranked by the
    Euclidean distance of unit grids at their best shift, sqrt(2 - 2 shift_similarity),
    ties to the shortlist's order: the first k (indices, distances)."""
    order, near = np.full((len(indices), k), -1), np.full((len(indices), k), np.inf)
    database = torch.from_numpy(np.asarray(database_grids, dtype=np.float32))
    for q, candidates in enumerate(indices):
        candidates = candidates[candidates >= 0]
        if not len(candidates):
            continue
        query = torch.from_numpy(np.asarray(query_grids[q : q + 1], dtype=np.float32))
        s = shift_similarity(query, database[candidates])[0].double().numpy()
        d = np.sqrt(np.maximum(2.0 - 2.0 * s, 0.0))
        best = np.argsort(d, kind="stable")[:k]
        order[q, : len(best)], near[q, : len(best)] = candidates[best], d[best]
    return order, near


def recall_curve(indices: np.ndarray, truth: np.ndarray, n_max: int) -> np.ndarray:
    """R@1 .. R@n_max over the counted queries (NaN if none counts)."""
    counted = truth.any(axis=1)
    if not counted.any():
        return np.full(n_max, np.nan)
    top = indices[counted, :n_max]
    hits = np.take_along_axis(truth[counted], np.maximum(top, 0), axis=1) & (top >= 0)
    return (np.cumsum(hits, axis=1) > 0).mean(axis=0)


def f1_max(distances: np.ndarray, correct: np.ndarray, has_match: np.ndarray) -> tuple[float, float]:
    """(F1max, its threshold) from each searched query's top-1 distance, whether that top-1
    is a true match, and whether the query has one (rules in the module docstring).
    With no threshold giving a TP: (0.0, -inf)."""
    order = np.argsort(distances, kind="stable")
    d, c, h = distances[order], correct[order], has_match[order]
    tp, fp = np.cumsum(c), np.cumsum(~c)
    fn = h.sum() - np.cumsum(h)
    # A threshold accepts all queries up to the last of a run of equal distances.
    last = np.append(d[1:] != d[:-1], True)
    f1 = 2 * tp / np.maximum(2 * tp + fp + fn, 1)
    f1 = np.where(last, f1, -1.0)
    if len(f1) == 0 or f1.max() <= 0:
        return 0.0, -math.inf
    best = int(np.argmax(f1))
    return float(f1[best]), float(d[best])


MATCH_PRECISION = 0.95
"""The precision the service's match threshold is calibrated at (the manifest states it)."""


def threshold_at_precision(distances: np.ndarray, correct: np.ndarray, precision: float) -> float | None:
    """The largest top-1 distance threshold at which the accepted queries (distance <= it) are
    correct at least `precision` of the time; None when no threshold gets there.

    The precision of the accepted queries, swept from the nearest, need not fall steadily: the
    threshold is the farthest point where it still holds, so a few early mistakes do not
    condemn a descriptor whose far accepted matches are right."""
    order = np.argsort(distances, kind="stable")
    d, c = distances[order], correct[order]
    accepted = np.arange(1, len(d) + 1)
    holds = (np.cumsum(c) / accepted >= precision) & np.append(d[1:] != d[:-1], True)
    return float(d[np.nonzero(holds)[0][-1]]) if holds.any() else None


def place_recognition(
    queries: np.ndarray,
    database: np.ndarray,
    eligible: np.ndarray,
    truth: np.ndarray,
    curve: int = 20,
    grids: tuple[np.ndarray, np.ndarray] | None = None,
) -> dict:
    """R@1, R@5, R@1%, the R@N curve (N = 1..curve), F1max and its threshold, the threshold
    at MATCH_PRECISION, and counts; with (query, database) `grids`, of the re-ranked shortlist."""
    one_percent = math.ceil(0.01 * len(database))
    depth = max(curve, one_percent, 5)
    indices, distances = rank(queries, database, eligible, max(depth, SHORTLIST) if grids else depth)
    if grids is not None:
        indices, distances = reranked(indices, *grids, depth)
    recalls = recall_curve(indices, truth, depth)
    searched = eligible.any(axis=1)
    top1 = indices[searched, 0]
    correct = truth[searched][np.arange(len(top1)), top1]
    f1, threshold = f1_max(distances[searched, 0], correct, truth[searched].any(axis=1))
    return {
        "recall@1": float(recalls[0]),
        "recall@5": float(recalls[4]),
        "recall@1%": float(recalls[one_percent - 1]),
        "recall_curve": recalls[:curve].tolist(),
        "f1max": f1,
        "threshold": threshold,
        "threshold_at_precision": threshold_at_precision(distances[searched, 0], correct, MATCH_PRECISION),
        "match_precision": MATCH_PRECISION,
        "queries_counted": int(truth.any(axis=1).sum()),
        "queries_searched": int(searched.sum()),
        "top_one_percent": one_percent,
    }


def participation_ratio(descriptors: np.ndarray) -> float:
    """The effective number of dimensions the descriptors spread over: (sum of the
    covariance's eigenvalues)^2 / sum of their squares. 1 when they vary along one direction
    only (collapse); reference/TRAINING.md measured 1.95 for the first shipped LPR."""
    x = np.asarray(descriptors, dtype=np.float64)
    eigenvalues = np.linalg.eigvalsh(np.cov(x - x.mean(0), rowvar=False))
    return float(eigenvalues.sum() ** 2 / max((eigenvalues**2).sum(), 1e-300))


def separation(queries: np.ndarray, database: np.ndarray, eligible: np.ndarray, truth: np.ndarray) -> dict:
    """Median distance of each counted query to its nearest true match and to its nearest
    eligible non-match: training must pull the first below the second."""
    q, d = np.asarray(queries, np.float64), np.asarray(database, np.float64)
    gaps = np.sqrt(np.maximum((q * q).sum(1)[:, None] + (d * d).sum(1)[None] - 2 * q @ d.T, 0.0))
    counted = truth.any(axis=1)
    if not counted.any():
        return {}
    true = np.where(truth, gaps, np.inf)[counted].min(axis=1)
    false = np.where(eligible & ~truth, gaps, np.inf)[counted].min(axis=1)
    false = false[np.isfinite(false)]  # a query whose every eligible scan is a match has none
    result = {"true_match_distance": float(np.median(true))}
    if len(false):
        result["nearest_false_distance"] = float(np.median(false))
    return result


SSIM_CHUNK = 16  # channel images per convolution


def ssim(restored: np.ndarray, clean: np.ndarray, data_range: float = 2.0) -> float:
    """Mean SSIM (Wang et al. 2004: 11 x 11 Gaussian window, sigma 1.5, K1 0.01, K2 0.03,
    valid positions only) over images (B, C, H, W) or (C, H, W), each channel alone.

    `data_range` 2: range images hold values in [-1, 1] (empty pixels are -1)."""
    x = torch.as_tensor(np.asarray(restored), dtype=torch.float64)
    y = torch.as_tensor(np.asarray(clean), dtype=torch.float64)
    if x.shape != y.shape:
        raise ValueError(f"SSIM of images of different shapes {tuple(x.shape)} and {tuple(y.shape)}")
    x, y = (t.reshape(-1, 1, *t.shape[-2:]) for t in (x, y))
    g = torch.exp(-((torch.arange(11, dtype=torch.float64) - 5) ** 2) / (2 * 1.5**2))
    window = (g[:, None] * g[None, :] / g.sum() ** 2)[None, None]

    def blur(t: torch.Tensor) -> torch.Tensor:
        return F.conv2d(t, window)

    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    # A few images at a time: a float64 convolution unfolds its input 121-fold (a 551-scan
    # test set at 64 x 256 would take 15 GB at once). Every image has as many positions,
    # so the mean is the mean of the chunks' sums.
    total = 0.0
    for k in range(0, len(x), SSIM_CHUNK):
        a, b = x[k : k + SSIM_CHUNK], y[k : k + SSIM_CHUNK]
        mx, my = blur(a), blur(b)
        vx, vy, cov = blur(a * a) - mx * mx, blur(b * b) - my * my, blur(a * b) - mx * my
        s = ((2 * mx * my + c1) * (2 * cov + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))
        total += float(s.sum())
    positions = (x.shape[-2] - 10) * (x.shape[-1] - 10)
    return total / (len(x) * positions)


def fss(restored: np.ndarray, clean: np.ndarray) -> float:
    """Feature similarity score: mean over scans of the cosine between the descriptors of
    the restored scan and of its clean twin, (N, D) each."""
    r = np.asarray(restored, dtype=np.float64)
    c = np.asarray(clean, dtype=np.float64)
    return float(np.mean((r * c).sum(1) / (np.linalg.norm(r, axis=1) * np.linalg.norm(c, axis=1))))


def to_clean(
    queries: np.ndarray, clean: np.ndarray, query_grids: np.ndarray | None, clean_grids: np.ndarray | None
) -> float:
    """Median over scans of the distance a map ranks by between each query's description and
    its clean scan's (row i with row i): the grids' at their best shift where there are
    grids, else the descriptors' Euclidean distance."""
    if query_grids is not None and clean_grids is not None:
        q, c = torch.from_numpy(query_grids), torch.from_numpy(clean_grids)
        s = torch.stack([shift_similarity(q[i : i + 1], c[i : i + 1])[0, 0] for i in range(len(q))])
        return float(np.median(np.sqrt(np.maximum(2.0 - 2.0 * s.double().numpy(), 0.0))))
    return float(np.median(np.linalg.norm(np.asarray(queries) - np.asarray(clean), axis=1)))
