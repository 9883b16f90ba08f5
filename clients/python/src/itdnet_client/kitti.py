"""A KITTI-layout sequence as map scans: `SEQ/velodyne/*.bin`, `SEQ/poses.txt` (the left
camera's poses, one 3 x 4 row per scan) and `SEQ/calib.txt` (its `Tr:` line, LiDAR to
camera); `SEQ/times.txt` when present. The LiDAR's pose in the world is Tr^-1 P Tr.
"""

from pathlib import Path

import numpy as np

from .client import Scan


class SequenceError(ValueError):
    """A sequence folder that cannot be read: the message names the file and line."""


def _rows(path: Path, width: int) -> np.ndarray:
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError:
            raise SequenceError(f"{path}, line {n}: not numbers: '{line[:60]}'") from None
        if len(values) != width or not np.isfinite(values).all():
            raise SequenceError(
                f"{path}, line {n}: {len(values)} numbers where {width} finite ones are expected"
            )
        rows.append(values)
    return np.array(rows, dtype=np.float64).reshape(-1, width)


def _homogeneous(rows: np.ndarray) -> np.ndarray:
    """(N, 12) row-major [R | t] -> (N, 4, 4)."""
    out = np.tile(np.eye(4), (len(rows), 1, 1))
    out[:, :3] = rows.reshape(-1, 3, 4)
    return out


def lidar_to_camera(calib: Path) -> np.ndarray:
    """`Tr` of a KITTI calib.txt, 4 x 4."""
    for n, line in enumerate(calib.read_text().splitlines(), 1):
        if line.startswith("Tr:"):
            try:
                return _homogeneous(np.array([[float(v) for v in line[3:].split()]]))[0]
            except ValueError:
                raise SequenceError(f"{calib}, line {n}: 'Tr:' is 12 numbers") from None
    raise SequenceError(f"{calib}: no 'Tr:' line")


def read_sequence(folder: str | Path) -> list[Scan]:
    """The scans of one sequence folder with their LiDAR poses; frame ids `NN/FRAME`."""
    folder = Path(folder)
    scans = sorted((folder / "velodyne").glob("*.bin"))
    if not scans:
        raise SequenceError(f"{folder / 'velodyne'}: no .bin scans")
    for name in ("poses.txt", "calib.txt"):
        if not (folder / name).is_file():
            raise SequenceError(f"{folder / name}: missing (a KITTI sequence has poses.txt and calib.txt)")
    camera = _homogeneous(_rows(folder / "poses.txt", 12))
    if len(camera) != len(scans):
        raise SequenceError(f"{folder / 'poses.txt'}: {len(camera)} poses for {len(scans)} scans")
    tr = lidar_to_camera(folder / "calib.txt")
    poses = np.linalg.inv(tr) @ camera @ tr
    times = folder / "times.txt"
    stamps = _rows(times, 1)[:, 0] if times.is_file() else np.full(len(scans), np.nan)
    if len(stamps) != len(scans):
        raise SequenceError(f"{times}: {len(stamps)} times for {len(scans)} scans")
    name = folder.name
    return [
        Scan(
            frame_id=f"{name}/{scan.stem}",
            pose=pose,
            points=scan,
            timestamp=None if np.isnan(stamp) else float(stamp),
            sequence=name,
            frame=int(scan.stem) if scan.stem.isdigit() else None,
        )
        for scan, pose, stamp in zip(scans, poses, stamps, strict=True)
    ]
