"""The itdnet service over HTTP (api/openapi.yaml): maps, uploads of one scan or a batch, queries.

    from itdnet_client import Client
    client = Client("http://127.0.0.1:8080", key="itd_...")
    answer = client.query("kitti-07", points)  # (N, 4) x y z intensity, or a file's bytes
    print(answer["places"][0]["frame_id"], answer["match"])

One connection is kept open and reopened when the server has closed it (it closes after an
error answer, or an idle connection). A 503 (the server is loading, or its queue is full)
and a 507 (its disk is full) are retried after the `Retry-After` the server sends, a few
times; every other error is an `ItdnetError` with the server's code, message and field.
Uploads are idempotent by frame id and queries change nothing, so a request cut off with
its connection is sent again. `Client(..., gzip=True)` sends scan bodies gzip-compressed
(`Content-Encoding: gzip`: 0.77 of a KITTI scan's bytes at level 1, for a cellular link).
"""

import gzip
import http.client
import io
import json
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote, urlencode, urlsplit

import numpy as np

# The formats the service reads, by file suffix: (manifest format, content type).
FORMATS = {
    ".bin": ("kitti", "application/octet-stream"),
    ".pcd": ("pcd", "application/x-pcd"),
    ".ply": ("ply", "application/x-ply"),
    ".npy": ("npy", "application/x-npy"),
    ".cdr": ("pointcloud2", "application/x-ros2-pointcloud2"),  # a serialized PointCloud2 message
}
RETRIED = (503, 507)


class ItdnetError(Exception):
    """An error answer: its HTTP status, the server's code and message, the field it names."""

    def __init__(self, status: int, code: str, message: str, field: str | None = None) -> None:
        where = f" ({field})" if field else ""
        super().__init__(f"{status} {code}: {message}{where}")
        self.status, self.code, self.message, self.field = status, code, message, field


@dataclass
class Body:
    """A scan as the service reads it: its bytes, their manifest format and content type."""

    data: bytes
    format: str
    content_type: str

    @classmethod
    def of(cls, scan: "np.ndarray | str | Path | Body") -> "Body":
        """An (N, 4) array (x y z intensity, as .npy) or a file by its suffix (`FORMATS`)."""
        if isinstance(scan, Body):
            return scan
        if isinstance(scan, np.ndarray):
            if scan.ndim != 2 or scan.shape[1] < 4:
                raise ValueError(f"points are (N, 4) x y z intensity, got an array of shape {scan.shape}")
            buffer = io.BytesIO()
            np.save(buffer, np.ascontiguousarray(scan[:, :4], dtype=np.float32))
            return cls(buffer.getvalue(), *FORMATS[".npy"])
        path = Path(scan)
        if path.suffix not in FORMATS:
            raise ValueError(f"{path}: not a scan file the service reads ({', '.join(FORMATS)})")
        return cls(path.read_bytes(), *FORMATS[path.suffix])


@dataclass
class Scan:
    """A map scan: the client's frame id, its LiDAR-to-world pose (4 x 4) and its points."""

    frame_id: str
    pose: np.ndarray
    points: "np.ndarray | str | Path | Body"
    timestamp: float | None = None
    sequence: str | None = None
    frame: int | None = None

    def meta(self, fmt: str) -> dict:
        """The scan's entry of a batch upload's manifest."""
        entry = {"frame_id": self.frame_id, "pose": pose_numbers(self.pose), "format": fmt}
        for key in ("timestamp", "sequence", "frame"):
            if getattr(self, key) is not None:
                entry[key] = getattr(self, key)
        return entry


def pose_numbers(pose: np.ndarray) -> list[float]:
    """A 4 x 4 (or 3 x 4) pose as the 12 row-major numbers of its [R | t]."""
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape not in ((4, 4), (3, 4)):
        raise ValueError(f"a pose is 4 x 4 or 3 x 4, got {pose.shape}")
    return [float(v) for v in pose[:3].ravel()]


def multipart(parts: Sequence[tuple[str, str, bytes]]) -> tuple[bytes, str]:
    """(name, content type, bytes) parts as a multipart/form-data body and its content type."""
    boundary = uuid.uuid4().hex
    out = io.BytesIO()
    for name, content_type, data in parts:
        out.write(f"--{boundary}\r\n".encode())
        out.write(f'Content-Disposition: form-data; name="{name}"; filename="{name}"\r\n'.encode())
        out.write(f"Content-Type: {content_type}\r\n\r\n".encode())
        out.write(data)
        out.write(b"\r\n")
    out.write(f"--{boundary}--\r\n".encode())
    return out.getvalue(), f"multipart/form-data; boundary={boundary}"


def source(sensor: str | None, intensity_scale: float | None) -> dict:
    """The request fields that say what scans are (empty: what the map holds)."""
    stated = {"sensor": sensor} if sensor else {}
    return stated | ({"intensity_scale": intensity_scale} if intensity_scale is not None else {})


class Client:
    """The service at `url` (http://host:port), with a key from `itdnet keys create`."""

    def __init__(
        self, url: str, key: str | None = None, timeout: float = 60.0, retries: int = 5, gzip: bool = False
    ) -> None:
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"'{url}': the server's address is http://HOST:PORT")
        self.url, self.key, self.timeout, self.retries = url.rstrip("/"), key, timeout, retries
        self.gzip = gzip
        self._parts = parts
        self._prefix = parts.path.rstrip("/")  # a server behind a proxy at http://HOST/PREFIX
        self._connection: http.client.HTTPConnection | None = None

    def close(self) -> None:
        if self._connection is not None:
            self._connection.close()
            self._connection = None

    def __enter__(self) -> "Client":
        return self

    def __exit__(self, *_) -> None:
        self.close()

    # The API, one method per endpoint.

    def health(self) -> dict:
        return self._json("GET", "/healthz")

    def ready(self) -> dict:
        """`/readyz`'s answer; an `ItdnetError` (503) while the server is still loading."""
        return self._json("GET", "/readyz", retry=False)

    def maps(self) -> list[dict]:
        return self._json("GET", "/v1/maps")["maps"]

    def map(self, map_id: str) -> dict:
        return self._json("GET", f"/v1/maps/{quote(map_id)}")

    def create_map(
        self,
        map_id: str,
        descriptor: str = "itdnet",
        index: str | None = None,
        keep_scans: bool = False,
        sensor: str | None = None,
        intensity_scale: float | None = None,
    ) -> dict:
        """A new map (`MapInfo`) of scans from `sensor` (hdl64 by default) whose intensities
        have full scale `intensity_scale` (by default the sensor's); `keep_scans` keeps each
        scan's points, so that the map can be described again when new graphs ship
        (`itdnet map redescribe`)."""
        spec = {"id": map_id, "descriptor": descriptor} | ({"index": index} if index else {})
        spec |= ({"keep_scans": True} if keep_scans else {}) | source(sensor, intensity_scale)
        return self._json("POST", "/v1/maps", json.dumps(spec).encode(), "application/json")

    def delete_map(self, map_id: str) -> None:
        self._request("DELETE", f"/v1/maps/{quote(map_id)}")

    def calibrate(
        self,
        map_id: str,
        precision: float | None = None,
        radius_m: float | None = None,
        exclude_recent: int | None = None,
    ) -> dict:
        """The map's own match threshold (`Calibration`), calibrated on its revisits (scans
        within `radius_m` of another, more than `exclude_recent` frames apart in a sequence)
        to keep `precision`, and recorded in the map: it decides the map's queries from then
        on. Each argument left out takes the server's default (0.95, 5 m, 50 frames). A large
        map takes minutes (1-2 ms a scan for itdnet maps, 25-50 ms for Scan Context): make
        the client with a `timeout` to match, since a request given up stops the calibration."""
        asked = {"precision": precision, "radius_m": radius_m, "exclude_recent": exclude_recent}
        body = json.dumps({k: v for k, v in asked.items() if v is not None}).encode()
        return self._json("POST", f"/v1/maps/{quote(map_id)}/calibration", body, "application/json")

    def clear_calibration(self, map_id: str) -> None:
        """Removes the map's own threshold: the descriptor's decides its queries again."""
        self._request("DELETE", f"/v1/maps/{quote(map_id)}/calibration")

    def upload(
        self, map_id: str, scan: Scan, sensor: str | None = None, intensity_scale: float | None = None
    ) -> dict:
        """One scan; the answer says whether it was added or was already there (`AddReport`).
        `sensor` and `intensity_scale` say what the scan is where it is not what the map holds."""
        body = Body.of(scan.points)
        meta = scan.meta(body.format)
        params = {"frame_id": meta["frame_id"], "pose": ",".join(repr(v) for v in meta["pose"])}
        params |= {k: meta[k] for k in ("timestamp", "sequence", "frame") if k in meta}
        params |= source(sensor, intensity_scale)
        path = f"/v1/maps/{quote(map_id)}/scans?{urlencode(params)}"
        return self._scans("POST", path, body.data, body.content_type)

    def upload_batch(
        self,
        map_id: str,
        scans: Sequence[Scan],
        sensor: str | None = None,
        intensity_scale: float | None = None,
    ) -> dict:
        """Many scans in one request, stored all or none (`sensor`, `intensity_scale`: as
        `upload`'s, for all of them)."""
        bodies = [Body.of(s.points) for s in scans]
        manifest = json.dumps([s.meta(b.format) for s, b in zip(scans, bodies, strict=True)]).encode()
        parts = [("manifest", "application/json", manifest)]
        parts += [(f"scan{n}", b.content_type, b.data) for n, b in enumerate(bodies)]
        data, content_type = multipart(parts)
        path = f"/v1/maps/{quote(map_id)}/batches"
        if stated := source(sensor, intensity_scale):
            path += f"?{urlencode(stated)}"
        return self._scans("POST", path, data, content_type)

    def query(
        self,
        map_id: str,
        scan: "np.ndarray | str | Path | Body",
        k: int = 5,
        restore: str = "auto",
        descriptor: str | None = None,
        sensor: str | None = None,
        intensity_scale: float | None = None,
    ) -> dict:
        """The map's `k` nearest places to one scan, nearest first, and the match decision.
        `sensor` and `intensity_scale` say what the scan is where it is not what the map holds
        (another scale is rescaled, and the answer's `scan` says so)."""
        body = Body.of(scan)
        params = {"k": k, "restore": restore} | ({"descriptor": descriptor} if descriptor else {})
        params |= source(sensor, intensity_scale)
        path = f"/v1/maps/{quote(map_id)}/query?{urlencode(params)}"
        return self._scans("POST", path, body.data, body.content_type)

    # HTTP.

    def _scans(self, method: str, path: str, body: bytes, content_type: str):
        """A request whose body carries scans: gzip-compressed when the client was made so."""
        if not self.gzip:
            return self._json(method, path, body, content_type)
        compressed = gzip.compress(body, compresslevel=1)
        return self._json(method, path, compressed, content_type, encoding="gzip")

    def _json(self, method: str, path: str, body: bytes | None = None, content_type: str = "", **options):
        """`_request`'s answer as JSON (`options`: its retry and encoding)."""
        return json.loads(self._request(method, path, body, content_type, **options) or b"null")

    def _request(
        self,
        method: str,
        path: str,
        body: bytes | None = None,
        content_type: str = "",
        retry: bool = True,
        encoding: str = "",
    ) -> bytes:
        headers = {"Content-Type": content_type} if content_type else {}
        if encoding:
            headers["Content-Encoding"] = encoding
        if self.key:
            headers["Authorization"] = f"Bearer {self.key}"
        for attempt in range(self.retries + 1):
            status, retry_after, data = self._exchange(method, path, body, headers)
            if status < 400:
                return data
            if not (retry and status in RETRIED and attempt < self.retries):
                raise _error(status, data)
            time.sleep(min(retry_after, 30.0))
        raise AssertionError("unreachable")

    def _exchange(
        self, method: str, path: str, body: bytes | None, headers: dict
    ) -> tuple[int, float, bytes]:
        """One request, sent again once on a new connection if the kept one was closed."""
        for attempt in range(2):
            try:
                connection = self._open()
                connection.request(method, self._prefix + path, body=body, headers=headers)
                response = connection.getresponse()
                data = response.read()
                if response.getheader("Connection", "").lower() == "close":
                    self.close()
                return response.status, float(response.getheader("Retry-After") or 1), data
            except TimeoutError:
                # Not sent again, and the connection closed: the server sees the request go
                # (a calibration then stops).
                self.close()
                raise
            except (ConnectionError, http.client.HTTPException):
                self.close()
                if attempt:
                    raise
        raise AssertionError("unreachable")

    def _open(self) -> http.client.HTTPConnection:
        if self._connection is None:
            kind = (
                http.client.HTTPSConnection if self._parts.scheme == "https" else http.client.HTTPConnection
            )
            self._connection = kind(self._parts.hostname, self._parts.port, timeout=self.timeout)
        return self._connection


def _error(status: int, data: bytes) -> ItdnetError:
    try:
        answer = json.loads(data)
        return ItdnetError(status, answer["code"], answer["message"], answer.get("field"))
    except (ValueError, KeyError, TypeError):
        return ItdnetError(status, "http", data.decode(errors="replace")[:200] or "(no body)")
