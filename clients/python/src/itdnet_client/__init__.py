"""A client of the itdnet service (api/openapi.yaml), and `itdnet-client push`, which uploads
a KITTI-layout sequence or a ROS 2 bag into a map.

    from itdnet_client import Client, read_sequence, push
    with Client("http://127.0.0.1:8080", key="itd_...") as client:
        push(client, "kitti-07", read_sequence("dataset/sequences/07"))
        print(client.query("kitti-07", "dataset/sequences/07/velodyne/000000.bin", k=1))
"""

from .bag import Bag, BagError, points_of
from .client import Body, Client, ItdnetError, Scan
from .kitti import SequenceError, read_sequence
from .push import PushReport, ensure_map, push

__all__ = [
    "Bag",
    "BagError",
    "Body",
    "Client",
    "ItdnetError",
    "PushReport",
    "Scan",
    "SequenceError",
    "ensure_map",
    "points_of",
    "push",
    "read_sequence",
]
