"""An Apollo-SouthBay run (Lu et al. 2019), as the dataset publishes it:

    ROOT/RUN/pcds/K.pcd                     scans, PCD with x y z intensity
    ROOT/RUN/poses/gt_poses.txt             K timestamp x y z qx qy qz qw, a line a scan

`RUN` is a run's folder (e.g. TestData/BaylandsToSeafood/2018-10-12); frames are the scan
numbers K, in order.
"""

from pathlib import Path

import numpy as np

from .. import points
from .kitti import DatasetError, Scan


def _rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of unit quaternions (x, y, z, w), (N, 4) -> (N, 3, 3)."""
    x, y, z, w = (q / np.linalg.norm(q, axis=1, keepdims=True)).T
    return np.stack(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    ).transpose(2, 0, 1)


def read_gt_poses(path: Path) -> dict[int, tuple[float, np.ndarray]]:
    """Scan number -> (time, 4 x 4 pose) of a `gt_poses.txt`; errors name the line."""
    table = {}
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        tokens = line.split()
        try:
            values = [float(t) for t in tokens]
        except ValueError:
            raise DatasetError(f"{path}, line {n}: not a number in '{line.strip()}'") from None
        if len(values) != 9:
            raise DatasetError(f"{path}, line {n}: {len(values)} values, expected 9 (K t x y z qx qy qz qw)")
        pose = np.eye(4)
        pose[:3, :3] = _rotation(np.array([values[5:9]]))[0]
        pose[:3, 3] = values[2:5]
        table[int(values[0])] = (values[1], pose)
    return table


class ApolloSequence:
    """One run: `len`, `[i]` -> `Scan`, `frames`, `positions`, `scans`, `format`."""

    format = "pcd"

    def __init__(self, root: str | Path, sequence: str) -> None:
        self.directory = Path(root) / sequence
        gt = self.directory / "poses" / "gt_poses.txt"
        for path in (self.directory / "pcds", gt):
            if not path.exists():
                raise DatasetError(
                    f"{self.directory}: no {path.relative_to(self.directory)}: not an Apollo run"
                )
        self.scans = sorted((self.directory / "pcds").glob("*.pcd"), key=lambda p: int(p.stem))
        if not self.scans:
            raise DatasetError(f"{self.directory / 'pcds'}: no .pcd scans")
        table = read_gt_poses(gt)
        self.frames = np.array([int(p.stem) for p in self.scans])
        missing = [k for k in self.frames if k not in table]
        if missing:
            raise DatasetError(f"{gt}: no pose for scan {missing[0]}.pcd")
        self.times = np.array([table[k][0] for k in self.frames])
        self.poses = np.stack([table[k][1] for k in self.frames])
        self.positions = self.poses[:, :3, 3]

    def __len__(self) -> int:
        return len(self.scans)

    def __getitem__(self, i: int) -> Scan:
        return Scan(points.read(self.scans[i], self.format), float(self.times[i]), self.poses[i])
