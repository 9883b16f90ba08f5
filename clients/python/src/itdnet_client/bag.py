"""A ROS 2 bag (sqlite3 or MCAP, read by `rosbags`) as map scans: each `sensor_msgs/PointCloud2`
of the points topic, posed by the nearest message in time of the poses topic
(`nav_msgs/Odometry` or `geometry_msgs/PoseStamped`, its pose taken as the LiDAR's in the
world; `lidar_in_body` gives the LiDAR's mounting when the poses are the vehicle's). A bag
without a poses topic is posed by KISS-ICP (`kiss-icp` from PyPI), which estimates the
LiDAR's poses from the clouds themselves, the first cloud's frame being the world.

PointCloud2 is read from its own layout: its field list says where x, y, z and the
intensity are in each point (any of the eight datatypes, either byte order, padding
anywhere). A cloud without an intensity field gets 0. NaN points (an organized cloud's
missing returns) are sent as they are: the service drops and counts them.
"""

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .client import Scan

# sensor_msgs/PointField datatypes.
DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
INTENSITY = ("intensity", "reflectivity", "i")
POINTS = "sensor_msgs/msg/PointCloud2"
POSES = ("nav_msgs/msg/Odometry", "geometry_msgs/msg/PoseStamped")


class BagError(ValueError):
    """A bag without the topics a map needs, or a cloud that cannot be read."""


def points_of(cloud) -> np.ndarray:
    """A PointCloud2 message as (N, 4) float32 x y z intensity."""
    fields = {f.name: f for f in cloud.fields}
    missing = [axis for axis in "xyz" if axis not in fields]
    if missing:
        raise BagError(f"the PointCloud2 has no field {', '.join(missing)} (fields: {', '.join(fields)})")
    order = ">" if cloud.is_bigendian else "<"
    names = ["x", "y", "z"] + [n for n in INTENSITY if n in fields][:1]
    for name in names:
        if fields[name].datatype not in DATATYPES:
            raise BagError(f"field {name}: datatype {fields[name].datatype} is not a PointField type")
    dtype = np.dtype(
        {
            "names": names,
            "formats": [order + DATATYPES[fields[n].datatype] for n in names],
            "offsets": [fields[n].offset for n in names],
            "itemsize": cloud.point_step,
        }
    )
    count = cloud.width * cloud.height
    data = np.asarray(cloud.data, dtype=np.uint8)
    rows = data.reshape(cloud.height, cloud.row_step)[:, : cloud.width * cloud.point_step]
    records = np.frombuffer(np.ascontiguousarray(rows).tobytes(), dtype=dtype, count=count)
    out = np.zeros((count, 4), dtype=np.float32)
    for column, name in enumerate(names):
        out[:, column] = records[name]
    return out


def _pose(message) -> np.ndarray:
    pose = message.pose.pose if hasattr(message.pose, "pose") else message.pose
    q, t = pose.orientation, pose.position
    x, y, z, w = q.x, q.y, q.z, q.w
    n = x * x + y * y + z * z + w * w
    if not n > 0:
        raise BagError("a pose with a zero quaternion")
    s = 2.0 / n
    out = np.eye(4)
    out[:3, :3] = [
        [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
        [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
        [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
    ]
    out[:3, 3] = [t.x, t.y, t.z]
    return out


def _stamp(message, fallback: int) -> int:
    header = getattr(message, "header", None)
    if header is None:
        return fallback
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


@dataclass
class Topics:
    points: str
    poses: str | None  # None: the bag has none, KISS-ICP estimates the poses


def topics(connections, points: str | None, poses: str | None) -> Topics:
    """The points and poses topics: the ones named, or the bag's only one of each type (no
    poses topic at all is None)."""

    def pick(named: str | None, types: tuple[str, ...], what: str, optional: bool) -> str | None:
        found = sorted({c.topic for c in connections if c.msgtype in types})
        if named is not None:
            if named not in found:
                raise BagError(f"no {what} topic '{named}' in the bag (its {what} topics: {found or 'none'})")
            return named
        if optional and not found:
            return None
        if len(found) != 1:
            raise BagError(f"the bag has {len(found)} {what} topics ({found}): name one with --{what}-topic")
        return found[0]

    return Topics(pick(points, (POINTS,), "points", False), pick(poses, POSES, "poses", True))


class Odometry:
    """KISS-ICP over a drive's clouds, in order: each cloud's LiDAR pose in the first one's
    frame. Deskewing is off (the clouds' per-point times are not read); ranges 2 to 100 m."""

    def __init__(self) -> None:
        try:
            from kiss_icp.config import load_config
            from kiss_icp.kiss_icp import KissICP
        except ImportError:
            raise BagError(
                "the bag has no poses topic, and estimating poses needs KISS-ICP: "
                "pip install 'itdnet-client[odometry]'"
            ) from None
        config = load_config(None)
        config.data.deskew = False
        config.data.min_range, config.data.max_range = 2.0, 100.0
        self.kiss = KissICP(config)

    def pose_of(self, points: np.ndarray) -> np.ndarray:
        """The pose of the next cloud, (N, 3+) points in the LiDAR's frame."""
        xyz = points[:, :3].astype(np.float64)
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        self.kiss.register_frame(xyz, np.zeros(len(xyz)))
        return self.kiss.last_pose.copy()


@contextmanager
def _open(path: Path):
    """The bag at `path`, read by rosbags. Bags that carry no message definitions (ROS 2
    Humble's sqlite3 bags) are read with the standard ones: PointCloud2, Odometry and
    PoseStamped have not changed between distributions."""
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise BagError("reading bags needs rosbags: pip install 'itdnet-client[bag]'") from None
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except (AnyReaderError, FileNotFoundError) as e:
        raise BagError(f"{path}: not a bag that rosbags can read ({e})") from None
    try:
        yield reader
    finally:
        reader.close()


class Bag:
    """The bag's clouds with their poses, read one at a time (a drive's clouds do not fit in
    memory); frame ids `BAG/NANOSECONDS` of each cloud's stamp. The poses are read when the
    bag is opened; a cloud with no pose within `max_gap_s` is an error naming it. Without a
    poses topic, KISS-ICP estimates them as the clouds are read (`Odometry`)."""

    def __init__(
        self,
        path: str | Path,
        points_topic: str | None = None,
        poses_topic: str | None = None,
        lidar_in_body: np.ndarray | None = None,
        max_gap_s: float = 0.1,
    ) -> None:
        self.path, self.max_gap_s = Path(path), max_gap_s
        self.mount = np.eye(4) if lidar_in_body is None else np.asarray(lidar_in_body, dtype=np.float64)
        stamps, poses = [], []
        with _open(self.path) as reader:
            self.topics = topics(reader.connections, points_topic, poses_topic)
            self.count = sum(c.msgcount for c in reader.connections if c.topic == self.topics.points)
            if self.topics.poses is None:
                Odometry()  # refuses now, not after the first upload, when KISS-ICP is missing
                return
            wanted = [c for c in reader.connections if c.topic == self.topics.poses]
            for connection, time, raw in reader.messages(connections=wanted):
                message = reader.deserialize(raw, connection.msgtype)
                stamps.append(_stamp(message, time))
                poses.append(_pose(message))
        if not poses:
            raise BagError(f"{self.path}: no message on {self.topics.poses}")
        order = np.argsort(stamps)
        self.stamps = np.asarray(stamps, dtype=np.int64)[order]
        self.poses = np.stack(poses)[order]

    def __len__(self) -> int:
        return self.count

    def pose_at(self, stamp: int) -> np.ndarray:
        nearest = int(np.abs(self.stamps - stamp).argmin())
        gap = abs(int(self.stamps[nearest]) - stamp) / 1e9
        if gap > self.max_gap_s:
            raise BagError(
                f"{self.path}: the cloud at {stamp} ns has no pose within {self.max_gap_s} s "
                f"(the nearest is {gap:.3f} s away)"
            )
        return self.poses[nearest] @ self.mount

    def __iter__(self) -> Iterator[Scan]:
        odometry = Odometry() if self.topics.poses is None else None
        with _open(self.path) as reader:
            wanted = [c for c in reader.connections if c.topic == self.topics.points]
            for connection, time, raw in reader.messages(connections=wanted):
                message = reader.deserialize(raw, connection.msgtype)
                stamp = _stamp(message, time)
                points = points_of(message)
                yield Scan(
                    frame_id=f"{self.path.stem}/{stamp}",
                    pose=self.pose_at(stamp) if odometry is None else odometry.pose_of(points),
                    points=points,
                    timestamp=stamp / 1e9,
                    sequence=self.path.stem,
                )
