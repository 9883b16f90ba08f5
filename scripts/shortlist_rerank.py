"""Issue 13, item 7: an ITDNet shortlist re-ranked by Scan Context, from two `itdnet eval`
runs on the same data (numpy only).

    .venv/bin/python scripts/shortlist_rerank.py RUNS/heldout [--shortlist 10]

For every SEQ_WEATHER with both an ITDNet run (ROW, default union) and a Scan Context run in
RUNS/heldout, the learned descriptors' `--shortlist` nearest eligible database scans are
re-ranked by Scan Context's column-shift distance (the same definition as
src/descriptor/scancontext.rs: 1 - the mean cosine of the columns non-empty in both,
minimised over shifts); prints R@1 of ITDNet, of Scan Context over the whole map, and of
the re-ranked shortlist, with the KITTI protocol of the runs (results.json's radius and
exclusion).

    .venv/bin/python scripts/shortlist_rerank.py RUNS/heldout --ring-key 10,50,100,200

instead re-ranks Scan Context's own shortlists, its nearest ring keys (the key a map's index
holds, compared by cosine as the index does), at each depth: what `itdnet query` and the
service lose by re-ranking fewer than the whole map (src/place/query.rs).
"""

import argparse
import json
from pathlib import Path

import numpy as np

RINGS, SECTORS = 20, 60


def unit_columns(matrices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, R, S) -> the spectra along sectors of the column-normalised matrices, and of the
    non-empty-column masks."""
    norms = np.linalg.norm(matrices, axis=1, keepdims=True)
    unit = np.divide(matrices, norms, out=np.zeros_like(matrices), where=norms > 0)
    return np.fft.fft(unit, axis=2), np.fft.fft(
        (norms[:, 0] > 0).astype(np.float64), axis=1
    )


def sc_distance(query: tuple, candidates: tuple) -> np.ndarray:
    """Scan Context distances of one query (spectra) to candidates (spectra): (C,)."""
    (qs, qm), (cs, cm) = query, candidates
    cosines = np.fft.ifft((np.conj(cs) * qs[None]).sum(axis=1), axis=1).real  # (C, S)
    common = np.rint(np.fft.ifft(np.conj(cm) * qm[None], axis=1).real)
    distance = np.where(common >= 1, 1.0 - cosines / np.maximum(common, 1), 1.0)
    return np.maximum(distance.min(axis=1), 0.0)


def load(run: Path) -> dict:
    result = json.loads((run / "results.json").read_text())
    arrays = {
        name: np.load(run / f"{name}.npy")
        for name in (
            "database",
            "queries",
            "database_frames",
            "query_frames",
            "database_positions",
            "query_positions",
        )
    }
    return {"config": result["config"], **arrays}


def recall_at_1(ranked: list[np.ndarray], truth: np.ndarray) -> float:
    """R@1 over the counted queries, from each query's ranked database indices."""
    counted = np.nonzero(truth.any(axis=1))[0]
    return float(
        np.mean([len(ranked[q]) > 0 and truth[q, ranked[q][0]] for q in counted])
    )


def compare(learned: dict, sc: dict, shortlist: int) -> list[float]:
    """R@1 of the learned descriptor, of Scan Context, and of the re-ranked shortlist."""
    config = learned["config"]
    frames, positions = learned["query_frames"], learned["query_positions"]
    eligible = (
        learned["database_frames"][None, :] < frames[:, None] - config["exclude_recent"]
    )
    gaps = np.linalg.norm(
        positions[:, None] - learned["database_positions"][None], axis=2
    )
    truth = eligible & (gaps <= config["radius"])
    q, d = learned["queries"].astype(np.float64), learned["database"].astype(np.float64)
    learned_distance = np.where(
        eligible, ((q[:, None] - d[None]) ** 2).sum(axis=2), np.inf
    )
    shape = (-1, RINGS, SECTORS)
    queries, database = (
        unit_columns(sc[k].reshape(shape).astype(np.float64))
        for k in ("queries", "database")
    )
    by_learned, by_sc, reranked = [], [], []
    for i in range(len(q)):
        order = np.argsort(learned_distance[i], kind="stable")
        by_learned.append(order[np.isfinite(learned_distance[i, order])])
        candidates = np.nonzero(eligible[i])[0]
        query = (queries[0][i], queries[1][i])
        distances = sc_distance(
            query, (database[0][candidates], database[1][candidates])
        )
        by_sc.append(candidates[np.argsort(distances, kind="stable")])
        short = by_learned[-1][:shortlist]
        distances = sc_distance(query, (database[0][short], database[1][short]))
        reranked.append(short[np.argsort(distances, kind="stable")])
    return [recall_at_1(ranked, truth) for ranked in (by_learned, by_sc, reranked)]


def protocol(run: dict) -> tuple[np.ndarray, np.ndarray]:
    """(eligible, truth) of a run, (Q, M), from its frames, positions and config."""
    config = run["config"]
    frames, positions = run["query_frames"], run["query_positions"]
    eligible = (
        run["database_frames"][None, :] < frames[:, None] - config["exclude_recent"]
    )
    gaps = np.linalg.norm(positions[:, None] - run["database_positions"][None], axis=2)
    return eligible, eligible & (gaps <= config["radius"])


def ring_key_depths(sc: dict, depths: list[int]) -> list[float]:
    """R@1 of Scan Context re-ranking its `depth` nearest ring keys, for each depth."""
    eligible, truth = protocol(sc)
    matrices = {
        k: sc[k].reshape(-1, RINGS, SECTORS).astype(np.float64)
        for k in ("queries", "database")
    }
    keys = {k: m.mean(axis=2) for k, m in matrices.items()}
    keys = {
        k: v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)
        for k, v in keys.items()
    }
    key_distance = np.where(
        eligible, 1.0 - keys["queries"] @ keys["database"].T, np.inf
    )
    queries, database = (
        unit_columns(matrices["queries"]),
        unit_columns(matrices["database"]),
    )
    recalls = []
    for depth in depths:
        ranked = []
        for i in range(len(key_distance)):
            order = np.argsort(key_distance[i], kind="stable")[:depth]
            order = order[np.isfinite(key_distance[i, order])]
            distances = sc_distance(
                (queries[0][i], queries[1][i]), (database[0][order], database[1][order])
            )
            ranked.append(order[np.argsort(distances, kind="stable")])
        recalls.append(recall_at_1(ranked, truth))
    return recalls


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("runs", type=Path)
    parser.add_argument("--row", default="union")
    parser.add_argument("--shortlist", type=int, default=10)
    parser.add_argument(
        "--ring-key",
        help="comma-separated depths: Scan Context's own ring-key shortlists",
    )
    args = parser.parse_args()
    if args.ring_key:
        depths = [int(d) for d in args.ring_key.split(",")]
        print(
            "| set | map scans | "
            + " | ".join(f"top-{d} ring keys" for d in depths)
            + " | whole map |"
        )
        print("|---|---|" + "---|" * (len(depths) + 1))
        for sc_run in sorted(args.runs.glob("*_scancontext")):
            sc = load(sc_run)
            cells = ring_key_depths(sc, [*depths, len(sc["database"])])
            where = sc_run.name.removesuffix("_scancontext").replace("_", " ")
            print(
                f"| {where} | {len(sc['database'])} | "
                + " | ".join(f"{c:.3f}" for c in cells)
                + " |"
            )
        return
    print(
        f"| set | ITDNet ({args.row}) | Scan Context | ITDNet top-{args.shortlist} re-ranked by Scan Context |"
    )
    print("|---|---|---|---|")
    for sc_run in sorted(args.runs.glob("*_scancontext")):
        where = sc_run.name.removesuffix("_scancontext")
        learned_run = args.runs / f"{where}_{args.row}"
        if (learned_run / "results.json").exists():
            cells = compare(load(learned_run), load(sc_run), args.shortlist)
            print(
                f"| {where.replace('_', ' ')} | "
                + " | ".join(f"{c:.3f}" for c in cells)
                + " |"
            )


if __name__ == "__main__":
    main()
