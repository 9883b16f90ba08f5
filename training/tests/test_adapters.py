"""The Boreas and Apollo-SouthBay adapters on small trees made of a real KITTI scan."""

import numpy as np
import pytest

from itdnet_training.data import ImageCache, Split
from itdnet_training.datasets import DatasetError, open_sequence
from itdnet_training.points import read
from itdnet_training.projection import Projection


def _real_scan(kitti) -> np.ndarray:
    return read(kitti / "sequences" / "00" / "velodyne" / "000000.bin")


def _boreas_run(root, points, stamps_us, pose_times):
    run = root / "boreas-2021-01-26-10-59"
    (run / "lidar").mkdir(parents=True)
    (run / "applanix").mkdir()
    records = np.zeros((len(points), 6), dtype="<f4")
    records[:, :4] = points
    for stamp in stamps_us:
        (run / "lidar" / f"{stamp}.bin").write_bytes(records.tobytes())
    rows = ["GPSTime,easting,northing,altitude,roll,pitch,heading"]
    rows += [f"{t},{10.0 * k},0,1,0,0,{0.1 * k}" for k, t in enumerate(pose_times)]
    (run / "applanix" / "lidar_poses.csv").write_text("\n".join(rows) + "\n")
    return run.name


def test_boreas_runs_pair_each_scan_with_its_pose_by_timestamp(tmp_path, kitti):
    points = _real_scan(kitti)
    stamps = [1611676800000000 + 100000 * k for k in (2, 0, 1)]  # listed out of order
    name = _boreas_run(tmp_path, points, stamps, sorted(stamps))
    run = open_sequence("boreas", tmp_path, name)
    assert len(run) == 3 and run.frames.tolist() == [0, 1, 2] and run.format == "boreas"
    assert np.allclose(run.positions[:, 0], [0.0, 10.0, 20.0])
    assert np.array_equal(run[1].points, points) and run[1].time == pytest.approx(1611676800.1)
    image = Split(run, run, ImageCache(Projection.preset("hdl64"))).image(0, degraded=False)
    assert np.array_equal(image, Projection.preset("hdl64").project(points))


def test_boreas_scans_without_a_pose_near_in_time_are_refused(tmp_path, kitti):
    name = _boreas_run(tmp_path, _real_scan(kitti)[:10], [1611676800000000], [1611676800.5])
    with pytest.raises(DatasetError, match="no pose within 5 ms of scan 1611676800000000.bin"):
        open_sequence("boreas", tmp_path, name)


def _pcd(points: np.ndarray) -> bytes:
    header = (
        "VERSION .7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        f"WIDTH {len(points)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(points)}\nDATA binary\n"
    )
    return header.encode() + points.astype("<f4").tobytes()


def test_apollo_runs_read_pcd_scans_and_quaternion_poses(tmp_path, kitti):
    points = _real_scan(kitti)[:1000]
    run = tmp_path / "TestData" / "BaylandsToSeafood" / "2018-10-12"
    (run / "pcds").mkdir(parents=True)
    (run / "poses").mkdir()
    for k in (1, 2, 10):
        (run / "pcds" / f"{k}.pcd").write_bytes(_pcd(points))
    # Scan 2 is turned 90 degrees about z: quaternion (0, 0, sin 45, cos 45).
    s = np.sqrt(0.5)
    lines = ["1 100.0 5 6 7 0 0 0 1", f"2 100.1 8 6 7 0 0 {s} {s}", "10 101.0 9 6 7 0 0 0 1"]
    (run / "poses" / "gt_poses.txt").write_text("\n".join(lines) + "\n")
    sequence = open_sequence("apollo", tmp_path, "TestData/BaylandsToSeafood/2018-10-12")
    assert sequence.frames.tolist() == [1, 2, 10] and sequence.format == "pcd"
    assert np.allclose(sequence.positions, [[5, 6, 7], [8, 6, 7], [9, 6, 7]])
    assert np.allclose(sequence[1].pose[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    assert np.array_equal(sequence[0].points, points)
    (run / "poses" / "gt_poses.txt").write_text("1 100.0 5 6 7 0 0 0 1\n2 100.1 8 6 7 0 0\n")
    with pytest.raises(DatasetError, match="line 2: 7 values, expected 9"):
        open_sequence("apollo", tmp_path, "TestData/BaylandsToSeafood/2018-10-12")
