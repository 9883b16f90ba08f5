"""`itdnet-client`: the service from a shell.

    itdnet-client --server http://127.0.0.1:8080 --key KEY push kitti-07 dataset/sequences/07
    itdnet-client push drive-1 drive.bag --points-topic /ouster/points --poses-topic /odom
    itdnet-client query kitti-07 scan.bin --k 3
    itdnet-client maps

The server and key also come from ITDNET_URL and ITDNET_KEY. A push creates its map when it
is missing (`--descriptor`, `--index`, `--keep-scans`, `--sensor`) and resumes where an earlier push stopped.
"""

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from .bag import Bag, BagError
from .client import Client, ItdnetError
from .kitti import SequenceError, read_sequence
from .push import ensure_map, push

MAP_OPTIONS = ("descriptor", "index", "keep_scans", "sensor", "intensity_scale")


def add_map_options(c: argparse.ArgumentParser) -> None:
    """The options of a new map (`MAP_OPTIONS`)."""
    c.add_argument("--descriptor", default="itdnet", choices=["itdnet", "scancontext", "itdnet-sc"])
    c.add_argument("--index", help="faiss index of a new map (auto by default: chosen by its size)")
    c.add_argument(
        "--keep-scans",
        action="store_true",
        help="a new map keeps each scan's points, so that `itdnet map redescribe` can describe it again",
    )
    add_source_options(c, "a new map's", "hdl64's")


def map_options(args: argparse.Namespace) -> dict:
    """What `add_map_options` read, as `Client.create_map`'s keywords."""
    return {k: getattr(args, k) for k in MAP_OPTIONS}


def add_source_options(c: argparse.ArgumentParser, whose: str, default: str) -> None:
    sensors = ["hdl64", "os1-64", "vls128", "hdl32", "vlp16"]
    c.add_argument("--sensor", choices=sensors, help=f"{whose} sensor ({default} by default)")
    scale = f"the full scale of {whose} intensities (by default the sensor's)"
    c.add_argument("--intensity-scale", type=float, help=scale)


def positive(text: str) -> int:
    """An argparse type: a whole number of at least 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a whole number: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"at least 1, not {value}")
    return value


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="itdnet-client", description=__doc__.split("\n\n")[0])
    p.add_argument("--server", default=os.environ.get("ITDNET_URL", "http://127.0.0.1:8080"))
    p.add_argument("--key", default=os.environ.get("ITDNET_KEY"), help="from `itdnet keys create`")
    p.add_argument(
        "--gzip", action="store_true", help="send scans gzip-compressed (0.77 of a KITTI scan's bytes)"
    )
    commands = p.add_subparsers(dest="command", required=True)

    c = commands.add_parser("push", help="upload a KITTI sequence folder or a ROS 2 bag into a map")
    c.add_argument("map")
    c.add_argument("source", type=Path, help="SEQ folder (velodyne/, poses.txt, calib.txt) or a bag")
    add_map_options(c)
    c.add_argument("--batch", type=positive, default=16, help="scans per upload")
    c.add_argument("--state", type=Path, help="acknowledged frame ids (default: .itdnet-push-MAP.txt)")
    c.add_argument("--points-topic", help="bag: the PointCloud2 topic (default: the only one)")
    c.add_argument("--poses-topic", help="bag: the Odometry or PoseStamped topic (default: the only one)")
    c.add_argument(
        "--lidar-in-body", help="bag: 12 comma-separated numbers, the LiDAR's [R | t] in the poses' frame"
    )

    c = commands.add_parser("query", help="the nearest places to one or more scan files")
    c.add_argument("map")
    c.add_argument("scans", nargs="+", type=Path)
    c.add_argument("--k", type=int, default=5)
    c.add_argument("--restore", default="auto", choices=["auto", "always", "never"])
    add_source_options(c, "the scans'", "the map's")

    commands.add_parser("maps", help="list the maps")
    c = commands.add_parser("create-map", help="create an empty map")
    c.add_argument("map")
    add_map_options(c)
    c = commands.add_parser("delete-map", help="delete a map and all its scans")
    c.add_argument("map")
    return p


def mounting(text: str | None) -> np.ndarray | None:
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(f"--lidar-in-body is 12 comma-separated numbers, got {text!r}") from None
    if len(values) != 12:
        raise ValueError(f"--lidar-in-body is 12 numbers, got {len(values)}")
    return np.vstack([np.reshape(values, (3, 4)), [0, 0, 0, 1]])


def run(args: argparse.Namespace) -> object:
    client = Client(args.server, args.key, gzip=args.gzip)
    if args.command == "maps":
        return client.maps()
    if args.command == "create-map":
        return client.create_map(args.map, **map_options(args))
    if args.command == "delete-map":
        client.delete_map(args.map)
        return {"deleted": args.map}
    if args.command == "query":
        stated = {"sensor": args.sensor, "intensity_scale": args.intensity_scale}
        answers = (client.query(args.map, s, args.k, args.restore, **stated) for s in args.scans)
        return [{"file": str(s)} | answer for s, answer in zip(args.scans, answers, strict=True)]
    if args.source.is_dir() and (args.source / "velodyne").is_dir():
        scans = read_sequence(args.source)
    else:
        scans = Bag(args.source, args.points_topic, args.poses_topic, mounting(args.lidar_in_body))
    info, created = ensure_map(client, args.map, map_options(args))
    state = args.state or Path(f".itdnet-push-{args.map}.txt")
    report = push(client, args.map, scans, len(scans), state, args.batch, fresh=info["scans"] == 0)
    return {"map": args.map, "created": created} | vars(report)


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        print(json.dumps(run(args), indent=2))
    except (ItdnetError, SequenceError, BagError, ValueError, OSError) as e:
        print(f"itdnet-client: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("itdnet-client: stopped; run the same push again to resume", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
