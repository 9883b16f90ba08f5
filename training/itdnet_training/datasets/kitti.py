"""A sequence in the KITTI odometry layout, the one real KITTI, Weather-KITTI (one such tree
per weather and severity) and the synthetic twin share:

    ROOT/sequences/NN/velodyne/NNNNNN.bin   scans, float32 x y z reflectance
    ROOT/sequences/NN/poses.txt             left-camera poses, one line per frame
    ROOT/sequences/NN/calib.txt             Tr, velodyne -> left camera
    ROOT/sequences/NN/times.txt             seconds, one line per frame

A tree may hold only some frames' scans (an extract, or a strided copy): the adapter serves
the frames whose scan is present, in frame order.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import points
from ..pose import read_kitti_protocol_positions, read_kitti_sequence


class DatasetError(ValueError):
    """A dataset folder was refused: the message names the path."""


@dataclass(frozen=True)
class Scan:
    points: np.ndarray  # (N, 4) float32: x, y, z, intensity in the sensor frame
    time: float  # seconds
    pose: np.ndarray  # (4, 4) float64: LiDAR frame to world frame


class KittiSequence:
    """One sequence: `len`, `[i]` -> `Scan`, `frames` (frame numbers) and `positions`
    (the protocol's positions: the left camera's, as the published revisit counts use)."""

    format = "kitti"

    def __init__(self, root: str | Path, sequence: str) -> None:
        self.directory = Path(root) / "sequences" / sequence
        for name in ("velodyne", "poses.txt", "calib.txt", "times.txt"):
            if not (self.directory / name).exists():
                raise DatasetError(f"{self.directory}: no {name}: not a KITTI-layout sequence")
        self.scans = sorted((self.directory / "velodyne").glob("*.bin"))
        if not self.scans:
            raise DatasetError(f"{self.directory / 'velodyne'}: no .bin scans")
        self.frames = np.array([int(p.stem) for p in self.scans])
        poses = read_kitti_sequence(self.directory)
        times = np.loadtxt(self.directory / "times.txt", ndmin=1)
        if self.frames[-1] >= min(len(poses), len(times)):
            raise DatasetError(
                f"{self.directory}: scan {self.scans[-1].name} has no pose or time "
                f"({len(poses)} poses, {len(times)} times)"
            )
        self.poses, self.times = poses[self.frames], times[self.frames]
        self.positions = read_kitti_protocol_positions(self.directory)[self.frames]

    def __len__(self) -> int:
        return len(self.scans)

    def __getitem__(self, i: int) -> Scan:
        return Scan(points.read(self.scans[i], self.format), float(self.times[i]), self.poses[i])
