"""The client against the real server: a ROS 2 bag made here from twin scans, pushed by the
installed `itdnet-client`, answers its own scans at top-1; pushes resume; errors say what.

The server is the repository's `itdnet` binary (ITDNET_BIN, else target/debug or
target/release), with the shipped graphs in onnx/.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from itdnet_client import Bag, BagError, Client, ItdnetError, Scan, points_of, read_sequence

ROOT = Path(__file__).resolve().parents[3]
CLIENT = Path(sys.executable).with_name("itdnet-client")


def itdnet() -> Path:
    for candidate in (
        os.environ.get("ITDNET_BIN"),
        ROOT / "target/debug/itdnet",
        ROOT / "target/release/itdnet",
    ):
        if candidate and Path(candidate).is_file():
            return Path(candidate)
    pytest.fail("no itdnet binary: cargo build (or set ITDNET_BIN)")


def simulate(out: Path, frames: str, stride: int) -> Path:
    """The twin of KITTI 07's `frames`, every `stride`-th: its sequence folder."""
    subprocess.run(
        [itdnet(), "simulate", "--world", "kitti", "--seq", "07", "--frames", frames]
        + ["--stride", str(stride), "--out", out],
        check=True,
        capture_output=True,
        cwd=ROOT,  # the real KITTI poses are found from there, ../shared/data/kitti
    )
    return out / "sequences" / "07"


@pytest.fixture(scope="module")
def twin(tmp_path_factory) -> Path:
    """Ten scans of the twin of KITTI 07, 60 frames apart: ten places."""
    return simulate(tmp_path_factory.mktemp("twin"), "0..600", 60)


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    """Twenty scans of the twin of KITTI 07, 0.2 s (about a metre) apart: a drive to follow."""
    return simulate(tmp_path_factory.mktemp("drive"), "100..140", 2)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    """(url, write key) of a server on a free loopback port."""
    data = tmp_path_factory.mktemp("serve")
    key = subprocess.run(
        [itdnet(), "keys", "create", "--data", data, "--name", "client-test", "--scope", "write"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    with open(data / "server.log", "w") as log:
        process = subprocess.Popen(
            [itdnet(), "serve", "--addr", "127.0.0.1:0", "--data", data, "--models", ROOT / "onnx"]
            + ["--provider", "cpu", "--workers", "2"],
            stdout=subprocess.PIPE,
            stderr=log,
            text=True,
        )
        line = process.stdout.readline().strip()
        assert line.startswith("listening on "), f"{line!r}; log: {(data / 'server.log').read_text()}"
        url = line.removeprefix("listening on ")
        client = Client(url, key)
        for _ in range(240):
            try:
                client.ready()
                break
            except (ItdnetError, OSError):
                time.sleep(0.5)
        yield url, key
        process.terminate()
        process.wait(30)


def quaternion(rotation: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix (its trace is positive for these poses or not)."""
    m = rotation
    w = np.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + m[0, 0] - m[1, 1] - m[2, 2])) / 2, m[2, 1] - m[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - m[0, 0] + m[1, 1] - m[2, 2])) / 2, m[0, 2] - m[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - m[0, 0] - m[1, 1] + m[2, 2])) / 2, m[1, 0] - m[0, 1])
    return float(x), float(y), float(z), float(w)


def write_bag(path: Path, scans: list[Scan], odometry: bool = True) -> None:
    """The scans as an Ouster-like PointCloud2 topic (48-byte points, intensity at byte 16,
    other fields between) and, with `odometry`, a nav_msgs/Odometry topic at the same stamps."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    t = store.types
    field = t["sensor_msgs/msg/PointField"]
    fields = [
        field("x", 0, 7, 1),
        field("y", 4, 7, 1),
        field("z", 8, 7, 1),
        field("intensity", 16, 7, 1),
        field("t", 20, 6, 1),
        field("ring", 26, 4, 1),
        field("range", 32, 6, 1),
    ]
    with Writer(path, version=9) as writer:
        clouds = writer.add_connection("/ouster/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        poses = writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store) if odometry else None
        for n, scan in enumerate(scans):
            kitti = np.fromfile(scan.points, dtype=np.float32).reshape(-1, 4)
            records = np.zeros((len(kitti), 48), dtype=np.uint8)
            records[:, 0:12] = kitti[:, :3].view(np.uint8).reshape(-1, 12)
            records[:, 16:20] = kitti[:, 3:4].view(np.uint8).reshape(-1, 4)
            stamp = t["builtin_interfaces/msg/Time"](sec=n // 10, nanosec=(n % 10) * 100_000_000)
            header = t["std_msgs/msg/Header"](stamp=stamp, frame_id="os_sensor")
            cloud = t["sensor_msgs/msg/PointCloud2"](
                header=header,
                height=1,
                width=len(kitti),
                fields=fields,
                is_bigendian=False,
                point_step=48,
                row_step=48 * len(kitti),
                data=records.ravel(),
                is_dense=True,
            )
            x, y, z, w = quaternion(scan.pose[:3, :3])
            position = t["geometry_msgs/msg/Point"](x=scan.pose[0, 3], y=scan.pose[1, 3], z=scan.pose[2, 3])
            pose = t["geometry_msgs/msg/Pose"](
                position=position, orientation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)
            )
            covariance = np.zeros(36)
            twist = t["geometry_msgs/msg/Twist"](
                linear=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                angular=t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            )
            message = t["nav_msgs/msg/Odometry"](
                header=header,
                child_frame_id="os_sensor",
                pose=t["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=covariance),
                twist=t["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=covariance),
            )
            ns = n * 100_000_000
            writer.write(clouds, ns, store.serialize_cdr(cloud, cloud.__msgtype__))
            if poses is not None:
                writer.write(poses, ns, store.serialize_cdr(message, message.__msgtype__))


def push(url: str, key: str, *args: str, cwd: Path) -> dict:
    result = subprocess.run(
        [CLIENT, "--server", url, "--key", key, "push", *args], capture_output=True, text=True, cwd=cwd
    )
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout)


def test_a_pushed_ros2_bag_builds_a_map_that_answers_its_own_scans_at_top_1(twin, server, tmp_path):
    url, key = server
    scans = read_sequence(twin)
    bag = tmp_path / "drive"
    write_bag(bag, scans)
    report = push(url, key, "drive", str(bag), "--batch", "4", cwd=tmp_path)
    assert (report["created"], report["added"], report["skipped"]) == (True, len(scans), 0)
    client = Client(url, key, gzip=True)  # the queries' scans gzip-compressed
    assert client.map("drive")["scans"] == len(scans)
    for n, scan in enumerate(scans):
        answer = client.query("drive", scan.points, k=1)
        assert answer["places"][0]["frame_id"] == f"drive/{n * 100_000_000}", answer
        assert answer["match"], answer
        np.testing.assert_allclose(
            np.reshape(answer["places"][0]["pose"], (4, 4)), scan.pose, atol=1e-3
        )  # KITTI's Tr is not quite a rotation


def test_a_bag_without_poses_is_posed_by_kiss_icp_and_builds_a_map_that_answers_its_scans(
    drive, server, tmp_path
):
    url, key = server
    scans = read_sequence(drive)
    bag = tmp_path / "unposed"
    write_bag(bag, scans, odometry=False)
    # KISS-ICP's poses, in the first scan's frame, against the twin's own.
    truth = [np.linalg.inv(scans[0].pose) @ s.pose for s in scans]
    estimated = [s.pose for s in Bag(bag)]
    path = sum(np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(truth, truth[1:], strict=False))
    error = max(np.linalg.norm(e[:3, 3] - t[:3, 3]) for e, t in zip(estimated, truth, strict=True))
    assert path > 15 and error < 0.5, (path, error)

    report = push(url, key, "unposed", str(bag), "--descriptor", "scancontext", cwd=tmp_path)
    assert (report["created"], report["added"]) == (True, len(scans))
    client = Client(url, key)
    for n, scan in enumerate(scans):
        answer = client.query("unposed", scan.points, k=1)
        assert answer["places"][0]["frame_id"] == f"unposed/{n * 100_000_000}", answer


def test_a_second_push_skips_what_the_first_stored_and_without_its_state_changes_nothing(
    twin, server, tmp_path
):
    url, key = server
    again = push(url, key, "kitti-07", str(twin), "--descriptor", "scancontext", cwd=tmp_path)
    assert (again["created"], again["added"]) == (True, 10)
    assert push(url, key, "kitti-07", str(twin), cwd=tmp_path)["skipped"] == 10
    (tmp_path / ".itdnet-push-kitti-07.txt").unlink()
    assert push(url, key, "kitti-07", str(twin), cwd=tmp_path)["unchanged"] == 10


def test_a_push_into_a_map_deleted_and_created_again_uploads_every_scan_again(twin, server, tmp_path):
    url, key = server
    assert push(url, key, "recreated", str(twin), "--descriptor", "scancontext", cwd=tmp_path)["added"] == 10
    client = Client(url, key)
    client.delete_map("recreated")
    client.create_map("recreated", descriptor="scancontext")
    again = push(url, key, "recreated", str(twin), cwd=tmp_path)  # the same state file
    assert (again["created"], again["added"], again["skipped"]) == (False, 10, 0)
    assert client.map("recreated")["scans"] == 10


def test_a_batch_below_one_scan_is_refused_before_anything_is_read(tmp_path):
    result = subprocess.run(
        [CLIENT, "push", "m", str(tmp_path / "none"), "--batch", "0"], capture_output=True, text=True
    )
    assert result.returncode == 2 and "--batch: at least 1, not 0" in result.stderr, result.stderr


def test_a_server_behind_a_path_prefix_is_asked_under_that_prefix():
    import http.server
    import threading

    paths = []

    class Proxy(http.server.BaseHTTPRequestHandler):
        def do_GET(self):  # noqa: N802 (http.server's name)
            paths.append(self.path)
            body = b'{"maps": []}'
            self.send_response(200)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def log_message(self, *args):
            pass

    with http.server.HTTPServer(("127.0.0.1", 0), Proxy) as proxy:
        threading.Thread(target=proxy.serve_forever, daemon=True).start()
        assert Client(f"http://127.0.0.1:{proxy.server_port}/itdnet/").maps() == []
        proxy.shutdown()
    assert paths == ["/itdnet/v1/maps"]


def test_server_errors_carry_their_code_and_field(twin, server):
    url, key = server
    with pytest.raises(ItdnetError) as refused:
        Client(url, "itd_not-a-key").maps()
    assert refused.value.status == 401
    with pytest.raises(ItdnetError) as missing:
        Client(url, key).query("no-such-map", np.zeros((10, 4), dtype=np.float32))
    assert (missing.value.status, missing.value.code) == (404, "not_found")


def test_a_map_driven_twice_is_calibrated_and_its_queries_then_decided_by_its_own_threshold(twin, server):
    url, key = server
    client = Client(url, key)
    places = read_sequence(twin)
    client.create_map("twice")
    with pytest.raises(ItdnetError) as refused:
        client.calibrate("twice")
    assert (refused.value.status, refused.value.code) == (409, "conflict"), refused.value
    # The ten places, driven past twice: each scan's revisit is its place's other scan.
    for drive in ("a", "b"):
        scans = [Scan(f"{drive}{s.frame}", s.pose, s.points, sequence=drive, frame=s.frame) for s in places]
        client.upload_batch("twice", scans)
    calibration = client.calibrate("twice", precision=0.9)
    assert (calibration["precision"], calibration["revisits"], calibration["recall"]) == (0.9, 20, 1.0)
    assert client.map("twice")["calibration"] == calibration
    answer = client.query("twice", places[4].points, k=1)
    assert (answer["threshold"], answer["threshold_precision"]) == (calibration["threshold"], 0.9), answer
    client.clear_calibration("twice")
    assert client.map("twice")["calibration"] is None


def test_eight_bit_scans_fit_an_os1_map_and_are_refused_by_an_hdl64_map_unless_rescaled(twin, server):
    url, key = server
    client = Client(url, key)
    read = [(s, np.fromfile(s.points, np.float32).reshape(-1, 4)) for s in read_sequence(twin)[:3]]
    scans = [Scan(s.frame_id, s.pose, points) for s, points in read]
    eight_bit = [Scan(s.frame_id, s.pose, s.points * np.array([1, 1, 1, 255], np.float32)) for s in scans]
    info = client.create_map("ouster", sensor="os1-64", keep_scans=True)
    assert (info["sensor"], info["intensity_scale"], info["keep_scans"]) == ("os1-64", 255.0, True)
    assert client.upload_batch("ouster", eight_bit)["added"] == 3
    answer = client.query("ouster", eight_bit[1].points, k=1)
    assert answer["places"][0]["frame_id"] == scans[1].frame_id and answer["match"], answer
    assert answer["scan"] == {"sensor": "os1-64", "intensity_scale": 255.0, "rescaled": False}

    client.create_map("reflectance")
    client.upload_batch("reflectance", scans)
    with pytest.raises(ItdnetError) as refused:
        client.query("reflectance", eight_bit[1].points)
    assert (refused.value.status, refused.value.field) == (422, "intensity_scale")
    answer = client.query("reflectance", eight_bit[1].points, k=1, intensity_scale=255)
    assert answer["scan"]["rescaled"] and answer["places"][0]["frame_id"] == scans[1].frame_id, answer


def test_a_bag_with_two_poses_topics_is_refused_naming_them(tmp_path):
    pytest.importorskip("rosbags")
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer(tmp_path / "two-poses", version=9) as writer:
        writer.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=store)
        writer.add_connection("/odom", "nav_msgs/msg/Odometry", typestore=store)
        writer.add_connection("/gnss", "geometry_msgs/msg/PoseStamped", typestore=store)
    with pytest.raises(BagError, match=r"2 poses topics \(\['/gnss', '/odom'\]\)"):
        Bag(tmp_path / "two-poses")


def test_a_bag_without_message_definitions_is_read_and_a_folder_that_is_no_bag_is_refused(twin, tmp_path):
    import sqlite3

    scans = read_sequence(twin)[:2]
    bag = tmp_path / "humble"
    write_bag(bag, scans)
    # Humble's sqlite3 bags carry no message definitions.
    with sqlite3.connect(next(bag.glob("*.db3"))) as db:
        db.execute("DELETE FROM message_definitions")
    read = list(Bag(bag))
    assert len(read) == 2
    np.testing.assert_allclose(read[1].pose, scans[1].pose, atol=1e-3)
    (tmp_path / "not-a-bag").mkdir()
    with pytest.raises(BagError, match="not-a-bag: not a bag that rosbags can read"):
        Bag(tmp_path / "not-a-bag")


def cloud(records: np.ndarray, fields, big: bool, row_padding: int = 0) -> SimpleNamespace:
    step = records.dtype.itemsize
    rows = records.view(np.uint8).reshape(2, -1)
    padded = np.concatenate([rows, np.zeros((2, row_padding), dtype=np.uint8)], axis=1)
    return SimpleNamespace(
        fields=[SimpleNamespace(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=big,
        point_step=step,
        row_step=padded.shape[1],
        width=len(records) // 2,
        height=2,
        data=padded.ravel(),
    )


def test_pointcloud2_is_read_from_its_field_list_in_either_byte_order_with_padding():
    for big in (False, True):
        order = ">" if big else "<"
        dtype = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": [order + "f8"] * 3 + ["u1"],
                          "offsets": [8, 16, 24, 0], "itemsize": 40})  # fmt: skip
        records = np.zeros(6, dtype=dtype)
        records["x"], records["y"], records["z"] = np.arange(6), -np.arange(6), 0.5
        records["intensity"] = [0, 10, 20, 30, 40, 255]
        fields = [("x", 8, 8), ("y", 16, 8), ("z", 24, 8), ("intensity", 0, 2)]
        points = points_of(cloud(records, fields, big, row_padding=5))
        assert points.dtype == np.float32 and points.shape == (6, 4)
        np.testing.assert_array_equal(points[:, 0], np.arange(6))
        np.testing.assert_array_equal(points[:, 3], [0, 10, 20, 30, 40, 255])


def test_a_cloud_without_intensity_gets_zero_and_one_without_z_is_refused():
    dtype = np.dtype({"names": ["x", "y", "z"], "formats": ["<f4"] * 3, "offsets": [0, 4, 8], "itemsize": 16})
    records = np.ones(4, dtype=dtype)
    points = points_of(cloud(records, [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)], big=False))
    assert (points[:, 3] == 0).all() and (points[:, :3] == 1).all()
    with pytest.raises(BagError, match="no field z"):
        points_of(cloud(records, [("x", 0, 7), ("y", 4, 7)], big=False))
