"""LDR: the restoration U-Net of ITDNet (paper section III-B), DDM and SAG blocks.

A weather-degraded range image (B, 2, H, W) goes in, its restoration comes out, as the
input plus a learned correction (the global input residual). Three stages down to the
latent H/8 x W/8 x 8C, a bottleneck, three stages up with skip connections; the kernel of
the spatial mixers grows with depth, as the paper says. Equation numbers below are the
paper's.

Where the authors' public code differs from the paper (one FMX and one SMX per block, an FFT
along channels, BatchNorm), this follows the paper: `../shared/reference/ITDNET.md`.
"""

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from ..projection import EMPTY
from .dft import RealDFT2

LEVELS = 4
"""Resolution levels: full, 1/2, 1/4 and the 1/8 bottleneck."""

IMAGE_CHANNELS = 2
"""Range and intensity (projection.py)."""


@dataclass(frozen=True)
class LDRConfig:
    channels: int = 8  # C: level l has C * 2**l channels, so the latent is 8C at H/8 x W/8
    blocks: tuple[int, ...] = (1, 1, 1, 1)  # DDM blocks per level; the decoder mirrors levels 0-2
    kernels: tuple[int, ...] = (3, 5, 7, 7)  # SMX depthwise kernel per level: grows with depth
    # Share of the horizontal spectrum each level's FMX gates (1 = the paper's full rfft2);
    # the rest passes through the residuals. See dft.py and docs/models.md for the cost.
    fmx_bands: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0)
    ffn_expansion: int = 2  # FFN hidden width over its input width
    sag_prompts: int = 5  # N semantic parameters per scale
    sag_sizes: tuple[tuple[int, int], ...] = ((2, 16), (4, 32))  # (h, w) of each scale's parameters
    # Ablation switches (train.py --ablate): False removes the component.
    fmx: bool = True  # the DDM's frequency mixers (without them a DDM mixes in space only)
    sag: bool = True  # the SAG block on the latent
    # False: the paper's restoration, the input plus a learned correction of every pixel.
    # True: the head gives one logit per pixel and the returns it takes for weather are
    # dropped, every other return kept as measured (docs/training.md, "Restoration by removal").
    removal: bool = False

    def __post_init__(self):
        for name in ("blocks", "kernels", "fmx_bands"):
            if len(getattr(self, name)) != LEVELS:
                raise ValueError(f"LDRConfig.{name} needs one entry per level ({LEVELS})")
        if any(k % 2 == 0 for k in self.kernels):
            raise ValueError("LDRConfig.kernels must be odd, so a feature map keeps its size")


class ChannelNorm(nn.Module):
    """LayerNorm over the channels of each pixel (LN in eqs. 1 and 5)."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.ones(channels, 1, 1))
        self.bias = nn.Parameter(torch.zeros(channels, 1, 1))
        self.eps = eps

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        mean = x.mean(dim=1, keepdim=True)
        var = (x - mean).pow(2).mean(dim=1, keepdim=True)
        return (x - mean) * torch.rsqrt(var + self.eps) * self.weight + self.bias


def _silence(conv: nn.Conv2d) -> None:
    """Zero the last layer of a residual branch, so the branch starts as nothing.

    Eqs. 2-4 have no normalisation: a mixer's output grows with the running value it is
    added to, and a deep stack of blocks whose branches start at full strength multiplies
    the features at every block. Starting each branch silent makes a fresh block the
    identity (the zero-initialised residuals of Goyal et al. 2017 and Fixup); training
    opens the branches (the convolution's weights still receive gradients).
    """
    nn.init.zeros_(conv.weight)
    nn.init.zeros_(conv.bias)


class FMX(nn.Module):
    """Frequency mixer, eqs. 6-8: rfft2 over (H, W), a sigmoid gate computed by a
    convolution on [Re, Im], the inverse transform.

    It returns the residual branch only: the "+ F0" of eq. 8 is the residual that eqs. 1
    and 3 write around the mixer. Counting both would add the input twice at every mixer
    (x2 per mixer that neither the sigmoid gate nor the GELUs can cancel: the small
    preset's output reached 8e4 at initialisation, see docs/models.md).

    The gate's convolution is 1 x 1: it mixes channels per frequency and treats every
    frequency alike, so one set of weights serves crops and full scans, whose spectra have
    different numbers of bins.
    """

    def __init__(self, channels: int, band: float) -> None:
        super().__init__()
        self.dft = RealDFT2(band)
        self.gate = nn.Conv2d(2 * channels, 2 * channels, kernel_size=1)
        # The gate starts almost closed, sigmoid(-4) = 0.018 at every frequency. With random
        # weights it would open wide on the DC bin, which grows as sqrt(H W), and make this
        # branch a copy of its input: the paper preset's output reached 1e6 at initialisation.
        nn.init.zeros_(self.gate.weight)
        nn.init.constant_(self.gate.bias, -4.0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        spectrum = self.dft.forward(x)  # (B, C, K, [re | im] 2H)
        # [Re, Im] as 2C channels for the gate: (B, C, K, 2, H) -> (B, C, 2, K, H).
        spectrum = spectrum.unflatten(-1, (2, h)).transpose(2, 3).reshape(b, 2 * c, -1, h)
        gated = torch.sigmoid(self.gate(spectrum)) * spectrum
        gated = gated.reshape(b, c, 2, -1, h).transpose(2, 3).flatten(-2)
        return self.dft.inverse(gated, w)


class SMX(nn.Module):
    """Spatial mixer, eqs. 9-10: twice x + GELU(PWConv(GELU(DWConv(x)))) with a large
    depthwise kernel.

    Like FMX it returns the residual branch, F_s - F_f, for eqs. 2 and 4 to add F_f once;
    the intermediate residual of eq. 9 stays inside.
    """

    def __init__(self, channels: int, kernel: int) -> None:
        super().__init__()
        self.mixers = nn.ModuleList(
            nn.Sequential(
                nn.Conv2d(channels, channels, kernel, padding=kernel // 2, groups=channels),
                nn.GELU(),
                nn.Conv2d(channels, channels, kernel_size=1),
                nn.GELU(),
            )
            for _ in range(2)
        )
        for mixer in self.mixers:
            _silence(mixer[2])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        first = self.mixers[0](x)
        return first + self.mixers[1](x + first)


class DDM(nn.Module):
    """Dual-domain mixer, eqs. 1-5: FMX, SMX, FMX, SMX with residuals, then LN + FFN."""

    def __init__(self, channels: int, kernel: int, band: float, expansion: int, fmx: bool = True) -> None:
        super().__init__()
        self.norm1 = ChannelNorm(channels) if fmx else None
        self.fmx1, self.fmx2 = (FMX(channels, band), FMX(channels, band)) if fmx else (None, None)
        self.smx1, self.smx2 = SMX(channels, kernel), SMX(channels, kernel)
        self.norm2 = ChannelNorm(channels)
        # The paper leaves the FFN unspecified: the usual pointwise expand, GELU, project.
        self.ffn = nn.Sequential(
            nn.Conv2d(channels, expansion * channels, kernel_size=1),
            nn.GELU(),
            nn.Conv2d(expansion * channels, channels, kernel_size=1),
        )
        _silence(self.ffn[2])

    def forward(self, f0: torch.Tensor) -> torch.Tensor:
        f1 = f0 + self.fmx1(self.norm1(f0)) if self.fmx1 is not None else f0
        f2 = f1 + self.smx1(f1)
        f3 = f2 + self.fmx2(f2) if self.fmx2 is not None else f2
        f4 = f3 + self.smx2(f3)
        return f4 + self.ffn(self.norm2(f4))


class SAG(nn.Module):
    """Semantic-aware generator, eqs. 11-13: per scale, softmax weights over N learnable
    semantic parameters from the globally pooled input; the weighted parameters resized to
    the input's size, summed over scales, and convolved."""

    def __init__(self, channels: int, prompts: int, sizes: tuple[tuple[int, int], ...]) -> None:
        super().__init__()
        self.weights = nn.ModuleList(nn.Linear(channels, prompts) for _ in sizes)
        self.prompts = nn.ParameterList(nn.Parameter(torch.randn(prompts, channels, h, w)) for h, w in sizes)
        self.conv = nn.Conv2d(channels, channels, kernel_size=3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        e = x.mean(dim=(2, 3))
        total = 0
        for linear, prompts in zip(self.weights, self.prompts, strict=True):
            w = torch.softmax(linear(e), dim=1)
            mixed = torch.einsum("bn,nchw->bchw", w, prompts)
            total = total + F.interpolate(mixed, size=x.shape[-2:], mode="bilinear", align_corners=False)
        return self.conv(total)


def _stage(config: LDRConfig, level: int) -> nn.Sequential:
    channels = config.channels * 2**level
    return nn.Sequential(
        *(
            DDM(channels, config.kernels[level], config.fmx_bands[level], config.ffn_expansion, config.fmx)
            for _ in range(config.blocks[level])
        )
    )


class LDR(nn.Module):
    """The restoration network: (B, 2, H, W) -> (B, 2, H, W), H and W multiples of 8."""

    def __init__(self, config: LDRConfig) -> None:
        super().__init__()
        self.config = config
        c = config.channels
        self.stem = nn.Conv2d(IMAGE_CHANNELS, c, kernel_size=3, padding=1)
        self.encoder = nn.ModuleList(_stage(config, level) for level in range(LEVELS - 1))
        # Down: 2 x 2 pixels to channels, then 4C -> 2C; up: 2C -> 4C, then channels to
        # 2 x 2 pixels. Both are pointwise: a 3 x 3 here would cost as much as a DDM block.
        self.down = nn.ModuleList(
            nn.Sequential(nn.PixelUnshuffle(2), nn.Conv2d(4 * c * 2**level, 2 * c * 2**level, 1))
            for level in range(LEVELS - 1)
        )
        self.bottleneck = _stage(config, LEVELS - 1)
        # One SAG, on the latent, as the paper says ("F_d first passes through an SAG block");
        # its semantic parameters are multi-scale. (The authors' code has one per stage.)
        self.sag = SAG(c * 2 ** (LEVELS - 1), config.sag_prompts, config.sag_sizes) if config.sag else None
        self.up = nn.ModuleList(
            nn.Sequential(nn.Conv2d(2 * c * 2**level, 4 * c * 2**level, 1), nn.PixelShuffle(2))
            for level in range(LEVELS - 1)
        )
        self.fuse = nn.ModuleList(nn.Conv2d(2 * c * 2**level, c * 2**level, 1) for level in range(LEVELS - 1))
        self.decoder = nn.ModuleList(_stage(config, level) for level in range(LEVELS - 1))
        self.head = (
            # Every layer at full resolution before the head is linear (stem, fuse): whether a
            # return is weather (near, faint, unlike its neighbours) is decided here, on the
            # features and the image itself, by two non-linear 3 x 3 layers.
            nn.Sequential(
                nn.Conv2d(c + IMAGE_CHANNELS, 2 * c, 3, padding=1),
                nn.GELU(),
                nn.Conv2d(2 * c, 2 * c, 3, padding=1),
                nn.GELU(),
                nn.Conv2d(2 * c, 1, 1),
            )
            if config.removal
            else nn.Conv2d(c, IMAGE_CHANNELS, kernel_size=3, padding=1)
        )

    def forward(self, image: torch.Tensor, logits: bool = False) -> torch.Tensor:
        """The restored image; with `logits` (removal only), the (B, 1, H, W) logits that a
        pixel's return is weather."""
        if logits and not self.config.removal:
            raise ValueError("only a removal LDR has weather logits")
        if image.shape[-2] % 8 or image.shape[-1] % 8:
            raise ValueError(
                f"the LDR halves images three times: {tuple(image.shape[-2:])} is not a multiple of 8"
            )
        x = self.stem(image)
        skips = []
        for stage, down in zip(self.encoder, self.down, strict=True):
            x = stage(x)
            skips.append(x)
            x = down(x)
        x = self.bottleneck(x)
        if self.sag is not None:
            x = x + self.sag(x)
        for level in reversed(range(LEVELS - 1)):
            x = self.up[level](x)
            x = self.decoder[level](self.fuse[level](torch.cat([x, skips[level]], dim=1)))
        if not self.config.removal:
            return image + self.head(x)
        weather = self.head(torch.cat([x, image], dim=1))
        if logits:
            return weather
        return torch.where(weather > 0, torch.full_like(image, float(EMPTY)), image)
