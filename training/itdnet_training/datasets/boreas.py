"""A Boreas run (Burnett et al. 2023), as the dataset publishes it:

    ROOT/RUN/lidar/TIMESTAMP.bin            scans, float32 x y z intensity laser time
    ROOT/RUN/applanix/lidar_poses.csv       one pose a scan: GPSTime, easting, northing, ...

`RUN` is the run's folder (e.g. boreas-2021-01-26-10-59); a scan's file name is its
timestamp in microseconds and its pose is the CSV row with the same time (within 5 ms, for
files that store seconds). Frames are numbered 0.. in time order.
"""

from pathlib import Path

import numpy as np

from .. import points
from ..pose import PoseError, read_boreas_csv
from .kitti import DatasetError, Scan

MATCH_S = 0.005  # a scan's pose is at most this far from it in time


def _seconds(stamps: np.ndarray) -> np.ndarray:
    """Timestamps in seconds, from microseconds when they are that large (after 1970 + 11 days)."""
    stamps = np.asarray(stamps, dtype=np.float64)
    return stamps / 1e6 if stamps.size and np.median(stamps) > 1e12 else stamps


class BoreasSequence:
    """One run: `len`, `[i]` -> `Scan`, `frames`, `positions`, `scans`, `format`."""

    format = "boreas"

    def __init__(self, root: str | Path, sequence: str) -> None:
        self.directory = Path(root) / sequence
        csv = self.directory / "applanix" / "lidar_poses.csv"
        for path in (self.directory / "lidar", csv):
            if not path.exists():
                raise DatasetError(
                    f"{self.directory}: no {path.relative_to(self.directory)}: not a Boreas run"
                )
        self.scans = sorted((self.directory / "lidar").glob("*.bin"), key=lambda p: int(p.stem))
        if not self.scans:
            raise DatasetError(f"{self.directory / 'lidar'}: no .bin scans")
        try:
            times, poses = read_boreas_csv(csv)
        except PoseError as e:
            raise DatasetError(str(e)) from e
        scan_times = _seconds([int(p.stem) for p in self.scans])
        pose_times = _seconds(times)
        nearest = np.clip(np.searchsorted(pose_times, scan_times), 1, len(pose_times) - 1)
        nearest -= np.abs(pose_times[nearest - 1] - scan_times) < np.abs(pose_times[nearest] - scan_times)
        if len(pose_times) == 1:
            nearest[:] = 0
        gap = np.abs(pose_times[nearest] - scan_times)
        if (gap > MATCH_S).any():
            scan = self.scans[int(np.argmax(gap > MATCH_S))]
            raise DatasetError(f"{csv}: no pose within {MATCH_S * 1e3:.0f} ms of scan {scan.name}")
        self.times, self.poses = scan_times, poses[nearest]
        self.frames = np.arange(len(self.scans))
        self.positions = self.poses[:, :3, 3]

    def __len__(self) -> int:
        return len(self.scans)

    def __getitem__(self, i: int) -> Scan:
        return Scan(points.read(self.scans[i], self.format), float(self.times[i]), self.poses[i])
