"""Training data: the range images of a sequence's clean and degraded scans, triplets for the
LPR, (degraded, clean) crops for the LDR.

A `Split` pairs one sequence of a clean tree with the same sequence of a degraded tree
(Weather-KITTI keeps one tree per weather; the same frame numbers in each, or a subset). Images come
from the project's one projection and are cached in memory (512 KiB a 64 x 1024 image: plan
the frame stride for long sequences).

Triplets follow the paper and the authors' thresholds: positives are the other frames
within `pos_m` metres of the query (the closest of those drawn, in descriptor space, is
chosen by the loss), negatives are frames farther than `neg_m`, drawn at random.
"""

import dataclasses
import hashlib
import json
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .datasets import DatasetError
from .points import read
from .projection import Projection


class ImageCache:
    """Range images by scan file, in memory and, given a folder, on disk.

    Projecting a 120k-point scan in numpy takes ~0.1 s, so a training set of a few thousand
    scans costs minutes per run; the disk cache keeps them across runs (and weathers of a
    sequence share their clean images). The folder is keyed by the projection, so a change
    of sensor or size never reads stale images.
    """

    def __init__(self, projection: Projection, folder: str | Path = "") -> None:
        self.projection = projection
        self.memory: dict[Path, np.ndarray] = {}
        self.folder = None
        if folder:
            spec = json.dumps(dataclasses.asdict(projection), sort_keys=True).encode()
            self.folder = Path(folder) / hashlib.sha256(spec).hexdigest()[:16]

    def _file(self, scan: Path) -> Path:
        return self.folder / (hashlib.sha256(str(scan.resolve()).encode()).hexdigest()[:24] + ".npy")

    def _from_disk(self, scan: Path) -> bool:
        """Loads a scan's image from the disk cache into memory; whether it was there."""
        if self.folder and self._file(scan).exists():
            self.memory[scan] = np.load(self._file(scan))
        return scan in self.memory

    def _keep(self, scan: Path, image: np.ndarray) -> None:
        """Keeps a new image in memory and on disk (written aside, then renamed: a killed
        run leaves no half-written image)."""
        self.memory[scan] = image
        if self.folder:
            path = self._file(scan)
            path.parent.mkdir(parents=True, exist_ok=True)
            np.save(path.with_suffix(".tmp.npy"), image)
            path.with_suffix(".tmp.npy").rename(path)

    def get(self, scan: Path, fmt: str = "kitti") -> np.ndarray:
        """The range image of a scan file in point format `fmt`."""
        if scan not in self.memory and not self._from_disk(scan):
            self._keep(scan, self.projection.project(read(scan, fmt)))
        return self.memory[scan]

    def warm(self, scans: list[tuple[Path, str]], workers: int = 2) -> None:
        """Projects the (scan, format) not cached yet in `workers` processes, with a progress bar."""
        missing = [(s, f) for s, f in dict.fromkeys(scans) if s not in self.memory and not self._from_disk(s)]
        if not missing:
            return
        with ProcessPoolExecutor(workers) as pool:
            paths, formats = zip(*missing, strict=True)
            images = pool.map(_project, [self.projection] * len(missing), paths, formats, chunksize=16)
            for scan, image in tqdm(zip(paths, images, strict=True), total=len(missing), desc="projecting"):
                self._keep(scan, image)


def _project(projection: Projection, scan: Path, fmt: str) -> np.ndarray:
    return projection.project(read(scan, fmt))


class Split:
    """One sequence: `image(i, degraded)` as (2, H, W) float32 and `positions` (N, 3)."""

    def __init__(
        self,
        clean,
        degraded,
        images: ImageCache,
        stride: int = 1,
    ):
        # A weather tree may hold a subset of the clean frames (`weather-twin --every`).
        in_clean = np.searchsorted(clean.frames, degraded.frames)
        found = in_clean < len(clean.frames)
        found[found] = clean.frames[in_clean[found]] == degraded.frames[found]
        if not found.all():
            missing = degraded.frames[~found][0]
            where = f"{degraded.directory}: frame {missing}"
            raise DatasetError(f"{where} has no clean scan in {clean.directory}")
        self.clean, self.degraded, self.images = clean, degraded, images
        self.projection = images.projection
        self.indices = np.arange(0, len(degraded), stride)  # into the degraded frames
        self.clean_indices = in_clean[self.indices]
        self.frames = degraded.frames[self.indices]
        self.positions = clean.positions[self.clean_indices]

    def __len__(self) -> int:
        return len(self.indices)

    def scan(self, i: int, degraded: bool) -> Path:
        if degraded:
            return self.degraded.scans[self.indices[i]]
        return self.clean.scans[self.clean_indices[i]]

    def image(self, i: int, degraded: bool) -> np.ndarray:
        return self.images.get(self.scan(i, degraded), (self.degraded if degraded else self.clean).format)

    def scans(self) -> list[tuple[Path, str]]:
        """Every scan the split reads, clean and degraded, with its point format."""
        sources = {False: self.clean, True: self.degraded}
        return [(self.scan(i, d), sources[d].format) for i in range(len(self)) for d in sources]


def mine(positions: np.ndarray, pos_m: float, neg_m: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per frame, its positives (other frames within pos_m) and negatives (beyond neg_m)."""
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=2)
    np.fill_diagonal(gaps, np.inf)
    positives = [np.nonzero(row <= pos_m)[0] for row in gaps]
    np.fill_diagonal(gaps, 0.0)
    negatives = [np.nonzero(row > neg_m)[0] for row in gaps]
    return positives, negatives


class Triplets:
    """Draws (query, positives, negatives) frame triplets across splits, with replacement."""

    def __init__(self, splits: list[Split], pos_m: float, neg_m: float) -> None:
        self.splits = splits
        self.mined = [mine(s.positions, pos_m, neg_m) for s in splits]
        self.queries = [
            (k, i)
            for k, (pos, neg) in enumerate(self.mined)
            for i in range(len(pos))
            if len(pos[i]) and len(neg[i])
        ]
        if not self.queries:
            raise DatasetError(
                f"no frame has both a positive within {pos_m} m and a negative beyond {neg_m} m"
            )

    def draw(self, rng: np.random.Generator, positives: int, negatives: int) -> tuple[Split, int, list, list]:
        k, i = self.queries[rng.integers(len(self.queries))]
        pos, neg = self.mined[k][0][i], self.mined[k][1][i]
        return self.splits[k], i, list(rng.choice(pos, positives)), list(rng.choice(neg, negatives))


def crop_pair(
    degraded: np.ndarray, clean: np.ndarray, rows: int, columns: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The same random rows x columns window of both images, flipped left-right half the time."""
    h, w = clean.shape[-2:]
    if rows > h or columns > w:
        raise ValueError(f"a {rows} x {columns} crop does not fit a {h} x {w} image")
    top, left = rng.integers(h - rows + 1), rng.integers(w - columns + 1)
    window = (slice(None), slice(top, top + rows), slice(left, left + columns))
    pair = degraded[window], clean[window]
    if rng.random() < 0.5:
        pair = tuple(p[:, :, ::-1] for p in pair)
    return tuple(np.ascontiguousarray(p) for p in pair)
