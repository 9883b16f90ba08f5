"""Training data: the range images of a sequence's clean and degraded scans, batches of places
in several views for the LPR, (degraded, clean) crops for the LDR.

A `Split` pairs one sequence of a clean tree with the same sequence of a degraded tree
(Weather-KITTI keeps one tree per weather; the same frame numbers in each, or a subset). Images come
from the project's one projection and are cached in memory (512 KiB a 64 x 1024 image: plan
the frame stride for long sequences).

Labels follow the authors' thresholds: positives are the other frames within `pos_m`
metres, negatives frames farther than `neg_m`; the losses mine the pairs of a batch.
"""

import dataclasses
import hashlib
import json
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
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
    sequence share their clean images). The folder is keyed by the projection and each file
    by its scan's path, size and modification time, so neither a change of sensor or size nor
    a scan rendered again reads stale images.
    """

    def __init__(self, projection: Projection, folder: str | Path = "") -> None:
        self.projection = projection
        self.memory: dict[Path, np.ndarray] = {}
        self.folder = None
        if folder:
            spec = json.dumps(dataclasses.asdict(projection), sort_keys=True).encode()
            self.folder = Path(folder) / hashlib.sha256(spec).hexdigest()[:16]

    def _file(self, scan: Path) -> Path:
        stat = scan.stat()
        key = f"{scan.resolve()}:{stat.st_size}:{stat.st_mtime_ns}"
        return self.folder / (hashlib.sha256(key.encode()).hexdigest()[:24] + ".npy")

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


@dataclass(frozen=True)
class View:
    """One image of a batch: split `split`, frame index `index`, degraded or clean."""

    split: int
    index: int
    degraded: bool


class Places:
    """Batches of places, each seen in several views, for losses over all pairs of a batch.

    A place is a training frame; its views are the frame degraded (the query the service
    gets), the frame clean, and a clean positive: a *revisit* (a frame within `pos_m` metres
    more than `revisit_gap` frames away, another pass of the road) wherever the frame has one,
    else a neighbour of the same pass. Revisits are the hard part (reference/TRAINING.md: a
    same-pass neighbour is easy, and positives drawn within 10 m were almost all such), so
    `revisit_share` of the places are drawn among the frames that have one.

    Hard negatives: given every training frame's nearest frames in descriptor space
    (`remember_neighbours`, from the current network), half of a batch's places are the
    nearest frame beyond `neg_m` of one of the others: places the network confuses, met in
    one batch. Labels come from positions: `pairs` says which views are positives (the same
    sequence, within `pos_m`) and which negatives (another sequence, or beyond `neg_m`).
    """

    def __init__(
        self, splits: list[Split], pos_m: float, neg_m: float, revisit_gap: int, revisit_share: float = 0.5
    ) -> None:
        self.splits, self.pos_m, self.neg_m, self.revisit_share = splits, pos_m, neg_m, revisit_share
        self.positives = [mine(s.positions, pos_m, neg_m)[0] for s in splits]
        self.revisits = [
            [p[np.abs(s.frames[p] - s.frames[i]) > revisit_gap] for i, p in enumerate(positives)]
            for s, positives in zip(splits, self.positives, strict=True)
        ]
        self.frames = [(k, i) for k, pos in enumerate(self.positives) for i in range(len(pos)) if len(pos[i])]
        self.with_revisit = [(k, i) for k, i in self.frames if len(self.revisits[k][i])]
        if not self.frames:
            raise DatasetError(f"no training frame has another within {pos_m} m")
        # A sequence's identity is its clean folder: its weathers are the same places.
        names = [str(s.clean.directory) for s in splits]
        self.sequence = np.array([names.index(n) for n in names])
        self.neighbours: list[np.ndarray] | None = None

    def remember_neighbours(self, neighbours: list[np.ndarray]) -> None:
        """Per split, (frames, n) indices of each frame's nearest frames in descriptor space
        within the same split, nearest first (from the current network)."""
        self.neighbours = neighbours

    def _hard_negative(self, k: int, i: int, rng: np.random.Generator) -> tuple[int, int] | None:
        if self.neighbours is None:
            return None
        positions = self.splits[k].positions
        far = [j for j in self.neighbours[k][i] if np.linalg.norm(positions[j] - positions[i]) > self.neg_m]
        far = [j for j in far if len(self.positives[k][j])]
        return (k, int(far[rng.integers(min(len(far), 3))])) if far else None

    def draw(self, rng: np.random.Generator, places: int) -> list[View]:
        """`places` places x 3 views (degraded, clean, clean positive), place by place."""
        chosen: list[tuple[int, int]] = []
        while len(chosen) < places:
            pool = (
                self.with_revisit if self.with_revisit and rng.random() < self.revisit_share else self.frames
            )
            k, i = pool[rng.integers(len(pool))]
            chosen.append((k, i))
            hard = self._hard_negative(k, i, rng) if len(chosen) < places else None
            if hard is not None:
                chosen.append(hard)
        views = []
        for k, i in chosen:
            revisits = self.revisits[k][i]
            positive = rng.choice(revisits if len(revisits) else self.positives[k][i])
            views += [View(k, i, True), View(k, i, False), View(k, int(positive), False)]
        return views

    def pairs(self, views: list[View]) -> tuple[np.ndarray, np.ndarray]:
        """(positive, negative) (V, V) bool masks over the views; the diagonal is neither."""
        sequence = self.sequence[[v.split for v in views]]
        positions = np.stack([self.splits[v.split].positions[v.index] for v in views])
        gaps = np.linalg.norm(positions[:, None] - positions[None], axis=2)
        same = sequence[:, None] == sequence[None]
        positive = same & (gaps <= self.pos_m)
        np.fill_diagonal(positive, False)
        return positive, ~same | (gaps > self.neg_m)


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
