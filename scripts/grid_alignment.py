"""What Scan Context's alignment search is worth against one-vector descriptors of the same
polar grid: docs/training.md, "Where the learned descriptor loses to Scan Context".

    .venv/bin/python scripts/grid_alignment.py --twin data/heldout11 \\
        --weather data/heldout11_weather --seq 00 --kind fog --exclude 10

Scan Context's grid of the points themselves (20 rings to 80 m, 60 sectors, the largest
height above the ground, sensor 2 m up), each sector's column L2-normalised as Scan Context
does; the queries are the sequence's scans under the moderate weather, the database its clean
scans; R@1 with the held-out protocol (true within 5 m, frames within --exclude of the query
excluded). Rows: Scan Context's distance (the best of every circular shift, through the FFT),
the same grids compared at shift 0 only, and three one-vector forms a dot product compares:
each ring's |DFT| (16 lowest bins), the DFT turned to a canonical heading (the phase of the
grid's first harmonic), and each frequency's ring-by-ring cross-spectrum.
"""

import argparse
from pathlib import Path

import numpy as np

RINGS, SECTORS, RANGE_M, SENSOR_HEIGHT_M, BINS = 20, 60, 80.0, 2.0, 16


def grid(path: Path) -> np.ndarray:
    """(RINGS, SECTORS) largest height above the ground, columns L2-normalised."""
    points = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    radius = np.hypot(points[:, 0], points[:, 1])
    keep = (radius > 0.5) & (radius < RANGE_M)
    points, radius = points[keep], radius[keep]
    ring = np.minimum((radius / RANGE_M * RINGS).astype(int), RINGS - 1)
    azimuth = (np.arctan2(points[:, 1], points[:, 0]) + np.pi) / (2 * np.pi)
    sector = np.minimum((azimuth * SECTORS).astype(int), SECTORS - 1)
    cells = np.zeros(RINGS * SECTORS)
    np.maximum.at(
        cells, ring * SECTORS + sector, np.maximum(points[:, 2] + SENSOR_HEIGHT_M, 0.0)
    )
    cells = cells.reshape(RINGS, SECTORS)
    return cells / np.maximum(np.linalg.norm(cells, axis=0, keepdims=True), 1e-9)


def magnitudes(grids: np.ndarray) -> np.ndarray:
    return np.abs(np.fft.fft(grids, axis=-1)[..., :BINS]).reshape(len(grids), -1)


def canonical(grids: np.ndarray) -> np.ndarray:
    spectrum = np.fft.fft(grids, axis=-1)[..., :BINS]
    first = spectrum[:, :, 1].sum(axis=1)
    turn = np.conj(first / np.maximum(np.abs(first), 1e-12))[:, None] ** np.arange(BINS)
    turned = spectrum * turn[:, None, :]
    return np.concatenate([turned.real, turned.imag], axis=-1).reshape(len(grids), -1)


def cross_spectra(grids: np.ndarray) -> np.ndarray:
    spectrum = np.fft.fft(grids, axis=-1)[..., :BINS]
    pairs = np.einsum("nrk,nsk->nkrs", spectrum, np.conj(spectrum))
    return np.concatenate([pairs.real, pairs.imag], axis=-1).reshape(len(grids), -1)


def recall(score, positions: np.ndarray, exclude: int) -> tuple[float, int]:
    """R@1 where score(i, candidates) ranks the database candidates of query i (higher is nearer)."""
    hits = counted = 0
    for i in range(len(positions)):
        candidates = np.arange(max(0, i - exclude))
        if len(candidates) == 0:
            continue
        if np.linalg.norm(positions[candidates] - positions[i], axis=1).min() > 5.0:
            continue
        counted += 1
        top = candidates[np.argmax(score(i, candidates))]
        hits += np.linalg.norm(positions[top] - positions[i]) <= 5.0
    return hits / counted, counted


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--twin", type=Path, required=True)
    parser.add_argument("--weather", type=Path, required=True)
    parser.add_argument("--seq", default="00")
    parser.add_argument("--kind", default="fog", choices=("fog", "snow", "rain"))
    parser.add_argument("--exclude", type=int, default=10)
    args = parser.parse_args()
    clean = args.twin / "sequences" / args.seq
    degraded = args.weather / f"{args.kind}_moderate" / "sequences" / args.seq
    positions = np.loadtxt(clean / "poses.txt").reshape(-1, 3, 4)[:, :, 3]
    frames = range(len(positions))
    database = np.stack([grid(clean / "velodyne" / f"{i:06d}.bin") for i in frames])
    queries = np.stack([grid(degraded / "velodyne" / f"{i:06d}.bin") for i in frames])

    db_spectrum, q_spectrum = (
        np.fft.fft(database, axis=-1),
        np.fft.fft(queries, axis=-1),
    )

    def best_shift(i, candidates):
        products = (np.conj(q_spectrum[i])[None] * db_spectrum[candidates]).sum(axis=1)
        return np.fft.ifft(products, axis=-1).real.max(axis=-1)

    rows = [("Scan Context (best of every shift)", best_shift)]
    flat_db, flat_q = (
        database.reshape(len(database), -1),
        queries.reshape(len(queries), -1),
    )
    rows.append(("the same grids at shift 0", lambda i, c: flat_q[i] @ flat_db[c].T))
    for name, form in (
        ("each ring's |DFT|", magnitudes),
        ("the DFT at a canonical heading", canonical),
        ("ring-by-ring cross-spectra", cross_spectra),
    ):
        d, q = form(database), form(queries)
        d, q = (
            d / np.linalg.norm(d, axis=1, keepdims=True),
            q / np.linalg.norm(q, axis=1, keepdims=True),
        )
        rows.append((name, lambda i, c, d=d, q=q: q[i] @ d[c].T))
    print(f"| {args.seq} {args.kind}: descriptor | R@1 | queries |\n|---|---|---|")
    for name, score in rows:
        r1, counted = recall(score, positions, args.exclude)
        print(f"| {name} | {r1:.3f} | {counted} |")


if __name__ == "__main__":
    main()
