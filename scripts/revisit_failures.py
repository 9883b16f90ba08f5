"""The queries a learned descriptor misses in one `itdnet eval` run, and whether the weather or
the revisit is to blame: docs/training.md, "Where the learned descriptor loses to Scan Context".

    .venv/bin/python scripts/revisit_failures.py RUNS/heldout/00_fog_union --exclude 10

Reads the run's database.npy, queries.npy and query_clean.npy (the descriptors) and their
positions; with the held-out protocol (true within 5 m, frames within --exclude of the query
excluded) prints each missed query: the distance to its true place, the frame found, and three
cosine distances: the fogged query to its clean self, and each of them to the revisited scan.
"""

import argparse
from pathlib import Path

import numpy as np

RADIUS_M = 5.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("--exclude", type=int, default=10)
    args = parser.parse_args()
    db, queries, clean = (
        np.load(args.run / f"{name}.npy")
        for name in ("database", "queries", "query_clean")
    )
    db_pos, query_pos = (
        np.load(args.run / "database_positions.npy"),
        np.load(args.run / "query_positions.npy"),
    )
    print(
        "| query | true place m | revisited | found | found m off | query - clean self | query - revisited | clean - revisited |"
    )
    print("|---|---|---|---|---|---|---|---|")
    counted = missed = 0
    for i in range(len(queries)):
        candidates = np.arange(max(0, i - args.exclude))
        if len(candidates) == 0:
            continue
        metres = np.linalg.norm(db_pos[candidates] - query_pos[i], axis=1)
        if metres.min() > RADIUS_M:
            continue
        counted += 1
        found = candidates[np.argmax(queries[i] @ db[candidates].T)]
        off = np.linalg.norm(db_pos[found] - query_pos[i])
        if off <= RADIUS_M:
            continue
        missed += 1
        true = candidates[np.argmin(metres)]
        print(
            f"| {i} | {metres.min():.1f} | {true} | {found} | {off:.1f} | {1 - queries[i] @ clean[i]:.3f} "
            f"| {1 - queries[i] @ db[true]:.3f} | {1 - clean[i] @ db[true]:.3f} |"
        )
    print(f"\n{missed} of {counted} counted queries missed")


if __name__ == "__main__":
    main()
