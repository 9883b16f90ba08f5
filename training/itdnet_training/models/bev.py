"""The bird's-eye branch of the LPR: Scan Context's cue, computed inside the graph.

A departure from the paper (docs/training.md says why): the range image alone did not
separate revisits on the twin, while Scan Context's polar grid of maximum heights did
(R@1 0.88 against 0.20). The branch reads the same (2, H, W) range image the LPR reads, and
the elevation of each of its rows (the graph's `row_elevation` input, which the service fills
from the scan's projection: another sensor's rows span another vertical field):

1. every pixel's range and its row's elevation give the point's height above the ground and
   its distance along the ground; the polar grid holds, per (ring, column), the largest
   height of the pixels that fall in the ring (0 where none does) and whether any does;
2. circular convolutions along the azimuth (columns wrap around) and ordinary ones across
   the rings;
3. the magnitude of each feature ring's DFT along the azimuth, its lowest frequencies: a
   rotation of the sensor shifts the columns, and a circular shift leaves the magnitudes
   where they were, so the features do not depend on the heading (a revisit driven the
   other way sees the same magnitudes); or, with `phase`, the DFT against the scan's own
   phase reference, as heading-invariant but keeping how the rings line up.

The DFT is a matmul with constant cos/sin matrices (`dft.py` says why), so the exported
graph holds only Conv, MatMul, comparisons, reductions and the rows' sines and cosines.
"""

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ..projection import row_elevations


@dataclass(frozen=True)
class BEVConfig:
    fov_up_deg: float = 3.0  # the projection's vertical field (hdl64's), to recover elevations
    fov_down_deg: float = -25.0
    r_max: float = 80.0  # the projection's range scale: the range channel is range / r_max
    sensor_height: float = 2.0  # metres above the ground (Scan Context's)
    # The rings span near_m..far_m along the ground (far_m 0: r_max), in `rings` of equal width.
    near_m: float = 0.0
    far_m: float = 0.0
    rings: int = 20
    sector_pool: int = 4  # columns max-pooled into one sector before the convolutions
    channels: tuple[int, ...] = (16, 32, 32)  # one 3 x 3 circular convolution per entry
    frequencies: int = 8  # lowest azimuth DFT bins kept (DC included)
    # False: each feature ring's |DFT|. True: its DFT against the scan's own phase reference
    # (the cross-spectrum), which keeps how the rings line up with one another (`cross_spectrum`).
    phase: bool = False
    # 0: none. Otherwise the branch also emits a grid of `grid` features per sector (B, grid,
    # sectors), compared over every circular shift (`shift_similarity`) as Scan Context
    # compares its polar grids: the alignment a one-vector descriptor cannot search.
    grid: int = 0


class PolarGrid(nn.Module):
    """(B, 2, H, W) range image -> (B, 2, rings, W): maximum height above the ground and
    occupancy per ring and column. Empty pixels (range < 0) fall in no ring.

    A pixel's height and ground distance need its row's elevation: the configured field's
    (the training sensor's) unless `forward` is given the elevations of the scan's own
    projection, as the exported graph always is (its `row_elevation` input), so that a
    sensor with another vertical field keeps its true heights."""

    def __init__(self, config: BEVConfig, height: int) -> None:
        super().__init__()
        self.config = config
        self.register_buffer(
            "elevation",
            torch.from_numpy(row_elevations(config.fov_up_deg, config.fov_down_deg, height)),
            persistent=False,
        )
        far = config.far_m or config.r_max
        ring = (far - config.near_m) / config.rings
        edges = config.near_m + torch.arange(config.rings + 1, dtype=torch.float32) * ring
        self.register_buffer("inner", edges[:-1].view(1, -1, 1, 1), persistent=False)
        self.register_buffer("outer", edges[1:].view(1, -1, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor, elevation: torch.Tensor | None = None) -> torch.Tensor:
        """`elevation`: (H,) radians of each row's centre (`row_elevations`)."""
        elevation = (self.elevation if elevation is None else elevation).view(1, -1, 1)
        scaled = image[:, 0]  # (B, H, W): range / r_max, -1 where empty
        valid = scaled > 0
        metres = scaled * self.config.r_max
        along = (metres * torch.cos(elevation))[:, None]  # (B, 1, H, W) metres along the ground
        above = (metres * torch.sin(elevation) + self.config.sensor_height).clamp(min=0.0)[:, None]
        inside = (along >= self.inner) & (along < self.outer) & valid[:, None]  # (B, R, H, W)
        heights = torch.where(inside, above, torch.zeros_like(above)).amax(dim=2)
        occupied = inside.any(dim=2).to(image.dtype)
        return torch.stack([heights, occupied], dim=1)


@functools.lru_cache(maxsize=16)
def _dft(sectors: int, kept: int) -> np.ndarray:
    """(sectors, 2 * kept) [cos | sin] of the lowest `kept` bins, scaled by 1 / sqrt(n)."""
    angle = 2.0 * np.pi * np.outer(np.arange(sectors), np.arange(kept)) / sectors
    return (np.concatenate([np.cos(angle), np.sin(angle)], axis=1) / math.sqrt(sectors)).astype(np.float32)


def _spectrum(x: torch.Tensor, kept: int) -> tuple[torch.Tensor, torch.Tensor]:
    """(B, C, R, S) -> the real and imaginary parts of the DFT's lowest `kept` bins along
    the last axis, each (B, C, R, kept)."""
    if kept > x.shape[-1] // 2 + 1:
        raise ValueError(f"{kept} frequencies do not fit {x.shape[-1]} sectors")
    both = x @ torch.from_numpy(_dft(x.shape[-1], kept)).to(x.device, x.dtype)
    return both[..., :kept], both[..., kept:]


def azimuth_spectrum(x: torch.Tensor, kept: int) -> torch.Tensor:
    """(B, C, R, S) -> (B, C, R, kept): |DFT| along the last axis, its lowest bins."""
    re, im = _spectrum(x, kept)
    return torch.sqrt(re * re + im * im + 1e-12)


def cross_spectrum(x: torch.Tensor, kept: int) -> torch.Tensor:
    """(B, C, R, S) -> (B, 2, C, R, kept): the DFT along the last axis times the conjugate
    of the scan's reference spectrum (the mean over channels and rings), [Re, Im].

    A circular shift by s sectors multiplies bin k of every ring by the same exp(-2 pi i k s
    / S), and the product with the conjugate reference cancels it: the features do not
    depend on the heading, yet unlike the magnitudes they keep each ring's phase relative to
    the others, the arrangement Scan Context recovers by trying every shift. The reference is
    scaled by its root-mean-square over the bins, so a bin where the reference is weak adds
    little rather than a noisy phase.
    """
    re, im = _spectrum(x, kept)
    ref_re, ref_im = re.mean(dim=(1, 2), keepdim=True), im.mean(dim=(1, 2), keepdim=True)
    scale = torch.rsqrt((ref_re * ref_re + ref_im * ref_im).mean(dim=-1, keepdim=True) + 1e-12)
    ref_re, ref_im = ref_re * scale, ref_im * scale
    return torch.stack([re * ref_re + im * ref_im, im * ref_re - re * ref_im], dim=1)


class BEVBranch(nn.Module):
    """(B, 2, H, W) range image -> (B, features) heading-invariant, L2-normalised, and, with
    `config.grid`, (B, grid, sectors) unit-norm sector features compared over shifts."""

    def __init__(self, config: BEVConfig, height: int) -> None:
        super().__init__()
        self.config = config
        self.grid = PolarGrid(config, height)
        layers, channels = [], 2
        for out in config.channels:
            conv = nn.Conv2d(channels, out, 3, padding=(1, 0))  # the azimuth is padded circularly
            nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
            nn.init.zeros_(conv.bias)
            layers.append(conv)
            channels = out
        self.convs = nn.ModuleList(layers)
        # Every sector's rings x channels to `grid` features: one linear map shared by the sectors.
        self.sector = nn.Conv1d(channels * config.rings, config.grid, 1) if config.grid else None

    @property
    def features(self) -> int:
        parts = 2 if self.config.phase else 1
        return parts * self.config.channels[-1] * self.config.rings * self.config.frequencies

    def forward(
        self, image: torch.Tensor, elevation: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        x = self.grid(image, elevation)
        pool = self.config.sector_pool
        if x.shape[-1] % pool:
            raise ValueError(f"{x.shape[-1]} columns are not a multiple of the sector pool {pool}")
        x = F.max_pool2d(x, (1, pool))
        for conv in self.convs:
            x = F.gelu(conv(torch.cat([x[..., -1:], x, x[..., :1]], dim=-1)))
        spectrum = cross_spectrum if self.config.phase else azimuth_spectrum
        vector = F.normalize(spectrum(x, self.config.frequencies).flatten(1), dim=1)
        if self.sector is None:
            return vector, None
        grid = F.normalize(self.sector(x.flatten(1, 2)).flatten(1), dim=1)
        return vector, grid.unflatten(1, (self.config.grid, x.shape[-1]))


def shift_similarity(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, D, S) and (M, D, S) unit-norm grids -> (N, M): for every pair, the largest inner
    product of a with b rolled by any of the S sectors (Scan Context's alignment search, as
    a similarity: 1 for a grid and any rotation of itself), through the FFT along S."""
    sectors = a.shape[-1]
    fa, fb = torch.fft.rfft(a.float(), dim=-1), torch.fft.rfft(b.float(), dim=-1)
    cross = torch.einsum("ndf,mdf->nmf", fa, fb.conj())
    return torch.fft.irfft(cross, n=sectors, dim=-1).amax(dim=-1)
