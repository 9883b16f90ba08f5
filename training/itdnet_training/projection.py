"""Spherical range projection: a point cloud to a 2 x H x W range image and back.

The twin of `src/lidar/projection.rs`; the specification is `docs/projection.md`. Both
implementations must produce the same image bit for bit, so training sees exactly what
the service sees. That is why every expression below is written in the same operations,
in the same order, in float64, as the Rust code (numpy evaluates each operation
separately and correctly rounded, never fused), and why `atan2` is a shared polynomial
rather than numpy's, whose last bit differs from the C library's and would move points
that sit on a pixel edge into the neighbouring pixel in one implementation only.
"""

import math
from dataclasses import dataclass

import numpy as np

EMPTY = np.float32(-1.0)
"""The value of both channels in a pixel no point fell into."""

# Coefficients c0..c9 of atan(t) / t as a polynomial in s = t^2 on t in [0, 1], a
# least-squares fit on Chebyshev nodes; the maximum error is 2.1e-9 rad (a pixel of a
# 1024-column image is 6.1e-3 rad). Copied from `projection.rs`.
ATAN_COEFFS = (
    0.9999999990537065,
    -0.3333329671515482,
    0.19998542266985928,
    -0.14264389793838728,
    0.10953449852559692,
    -0.08407879226728915,
    0.05804045200157317,
    -0.03126450656077119,
    0.010962443145423287,
    -0.001804490181199415,
)


def atan2(y: np.ndarray, x: np.ndarray) -> np.ndarray:
    """atan2(y, x) in (-pi, pi] by octant reduction and `ATAN_COEFFS`; 0 at the origin."""
    ax, ay = np.abs(x), np.abs(y)
    swap = ay > ax
    num = np.where(swap, ax, ay)
    den = np.where(swap, ay, ax)
    # Where den == 0 (the origin) t stays 0, so a = +0.0: the Rust code's early return.
    t = np.divide(num, den, out=np.zeros_like(num), where=den != 0.0)
    s = t * t
    p = np.full_like(s, ATAN_COEFFS[9])
    for c in ATAN_COEFFS[8::-1]:
        p = p * s + c
    a = p * t
    a = np.where(swap, math.pi / 2 - a, a)
    a = np.where(x < 0.0, math.pi - a, a)
    return np.where(y < 0.0, -a, a)


def row_elevations(fov_up_deg: float, fov_down_deg: float, height: int) -> np.ndarray:
    """(height,) float32: the elevation in radians of each row's centre of a projection with
    this vertical field (docs/projection.md), computed in float64 as the service does."""
    return _row_pitches(fov_up_deg, fov_down_deg, height, np.arange(height)).astype(np.float32)


def _row_pitches(fov_up_deg: float, fov_down_deg: float, height: int, rows: np.ndarray) -> np.ndarray:
    """The float64 elevation of the centre of each of `rows`, in the Rust code's operations."""
    up, fov = fov_up_deg * math.pi / 180.0, (fov_up_deg - fov_down_deg) * math.pi / 180.0
    return up - (rows + 0.5) / height * fov


class ProjectionError(ValueError):
    """A projection specification was refused."""


@dataclass(frozen=True)
class Projection:
    """Sensor geometry and the range image it is projected to (see docs/projection.md)."""

    sensor: str  # preset name
    fov_up_deg: float  # upper edge of the vertical field of view, degrees
    fov_down_deg: float  # lower edge, degrees (negative is below the horizon)
    height: int  # rows (beams)
    width: int  # columns over 360 degrees of azimuth (a power of two keeps FFTs fast)
    r_min: float  # nearer points are dropped (returns from the vehicle itself), metres
    r_max: float  # farther points are dropped; the range channel is range / r_max, metres
    intensity_scale: float  # the intensity channel is intensity / intensity_scale, in [0, 1]

    def __post_init__(self):
        if self.height <= 0 or self.width <= 0:
            raise ProjectionError("invalid projection: height and width must be positive")
        if not (self.fov_up_deg > self.fov_down_deg) or self.fov_up_deg > 90.0 or self.fov_down_deg < -90.0:
            raise ProjectionError("invalid projection: need -90 <= fov_down_deg < fov_up_deg <= 90")
        if not (self.r_min >= 0.0 and self.r_max > self.r_min and math.isfinite(self.r_max)):
            raise ProjectionError("invalid projection: need 0 <= r_min < r_max, finite")
        if not (self.intensity_scale > 0.0 and math.isfinite(self.intensity_scale)):
            raise ProjectionError("invalid projection: intensity_scale must be positive and finite")

    @staticmethod
    def preset(name: str) -> "Projection":
        """The preset called `name`: hdl64, os1-64, vls128, hdl32 or vlp16."""
        if name not in PRESETS:
            raise ProjectionError(f"unknown sensor '{name}': known sensors are {', '.join(PRESETS)}")
        return PRESETS[name]

    @property
    def fov_up(self) -> float:
        return self.fov_up_deg * math.pi / 180.0

    @property
    def fov(self) -> float:
        return (self.fov_up_deg - self.fov_down_deg) * math.pi / 180.0

    def row_elevations(self) -> np.ndarray:
        """(height,) float32: the elevation in radians of each row's centre."""
        return row_elevations(self.fov_up_deg, self.fov_down_deg, self.height)

    def pixels(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The points whose range lies in [r_min, r_max]: (index, row, col, range).

        Rows outside the vertical field are clamped to the edge rows, as OverlapTransformer
        does (KITTI has returns up to ~5 deg above +3 deg).
        """
        points = np.asarray(points, dtype=np.float32)
        x, y, z = (points[:, k].astype(np.float64) for k in range(3))
        rho = np.sqrt(x * x + y * y)
        r = np.sqrt(x * x + y * y + z * z)
        index = np.nonzero((r >= self.r_min) & (r <= self.r_max))[0]
        x, y, z, rho, r = x[index], y[index], z[index], rho[index], r[index]
        yaw = atan2(y, x)
        pitch = atan2(z, rho)
        u = (math.pi - yaw) * (self.width / (2.0 * math.pi))
        v = (self.fov_up - pitch) * (self.height / self.fov)
        col = np.minimum(np.maximum(np.floor(u), 0.0), self.width - 1).astype(np.int64)
        row = np.minimum(np.maximum(np.floor(v), 0.0), self.height - 1).astype(np.int64)
        return index, row, col, r

    def project(self, points: np.ndarray) -> np.ndarray:
        """Projects an (N, 4) cloud to a (2, H, W) float32 image: range / r_max, intensity.

        Per pixel the nearest point wins; of equally near points the first in the cloud.
        """
        points = np.asarray(points, dtype=np.float32)
        index, row, col, r = self.pixels(points)
        pixel = row * self.width + col
        # Sorted by pixel, then range, then index: the first of each pixel is the winner.
        order = np.lexsort((index, r, pixel))
        first = np.ones(len(order), dtype=bool)
        first[1:] = pixel[order][1:] != pixel[order][:-1]
        won = order[first]
        image = np.full((2, self.height * self.width), EMPTY, dtype=np.float32)
        image[0, pixel[won]] = (r[won] / self.r_max).astype(np.float32)
        intensity = points[index[won], 3].astype(np.float64)
        image[1, pixel[won]] = np.clip(intensity / self.intensity_scale, 0.0, 1.0).astype(np.float32)
        return image.reshape(2, self.height, self.width)

    def unproject(self, image: np.ndarray) -> np.ndarray:
        """The inverse: one point per pixel whose range lies in [r_min, r_max], at the pixel's
        centre direction, as an (N, 4) float32 cloud in row-major pixel order.

        Restored images are unprojected the same way, so a network output below r_min or
        above r_max (or `EMPTY`) yields no point. Unlike `project`, this uses numpy's cos
        and sin, so its output may differ from the Rust one in the last bit.
        """
        image = np.asarray(image, dtype=np.float32)
        if image.shape != (2, self.height, self.width):
            shape = " x ".join(map(str, image.shape))
            raise ProjectionError(f"a {self.sensor} image is 2 x {self.height} x {self.width}, got {shape}")
        r = image[0].astype(np.float64) * self.r_max
        row, col = np.nonzero((r >= self.r_min) & (r <= self.r_max))
        r = r[row, col]
        pitch = _row_pitches(self.fov_up_deg, self.fov_down_deg, self.height, row)
        yaw = math.pi * (1.0 - 2.0 * (col + 0.5) / self.width)
        # fmax, like Rust's f32::max, takes 0 over NaN.
        intensity = np.fmax(image[1, row, col], np.float32(0.0)).astype(np.float64) * self.intensity_scale
        xyz = (r * np.cos(pitch) * np.cos(yaw), r * np.cos(pitch) * np.sin(yaw), r * np.sin(pitch))
        return np.stack([*xyz, intensity], axis=1).astype(np.float32)


PRESETS = {
    # Velodyne HDL-64E as KITTI and OverlapTransformer use it: fov +3 to -25 deg, 64 x 1024.
    "hdl64": Projection("hdl64", 3.0, -25.0, 64, 1024, 2.0, 80.0, 1.0),
    # Ouster OS1-64 (MulRan): uniform beams over +16.6 to -16.6 deg, 64 x 1024.
    "os1-64": Projection("os1-64", 16.6, -16.6, 64, 1024, 1.0, 120.0, 255.0),
    # A 128-beam sensor (Velodyne VLS-128, as Boreas): +15 to -25 deg, 128 x 2048.
    "vls128": Projection("vls128", 15.0, -25.0, 128, 2048, 2.0, 200.0, 255.0),
    # Velodyne HDL-32E (NCLT, nuScenes): +10.67 to -30.67 deg, 32 x 1024.
    "hdl32": Projection("hdl32", 10.67, -30.67, 32, 1024, 1.0, 100.0, 255.0),
    # Velodyne VLP-16: +15 to -15 deg, 16 x 1024.
    "vlp16": Projection("vlp16", 15.0, -15.0, 16, 1024, 1.0, 100.0, 255.0),
}
