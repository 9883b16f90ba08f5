"""LPR: the place-recognition network of ITDNet (paper section III-C).

A range image (B, 2, H, W) becomes one L2-normalised descriptor (B, D):

1. a column-convolution stem, as in OverlapTransformer: (k x 1) kernels striding only down
   the rows collapse the H rows to H / 2**n and touch no neighbouring column; a final
   (1 x s) convolution merges s columns into one (s = 1 keeps every column);
2. one transformer layer over the columns: a token is a whole column (its rows x channels),
   so every column sees the whole scan;
3. a two-level Haar wavelet pyramid of the map (the LL band of each level is the next scale);
4. an MFT block per scale: Haar DWT into LL, LH, HL, HH, window self-attention in each
   sub-band with windows shaped for it, inverse DWT, plus the input (eqs. 18-21);
5. WPN: NetVLAD per scale, concatenated, Linear, LayerNorm, context gating, L2 (eqs. 22-24);
6. beside them, a departure from the paper: a bird's-eye branch (`bev.py`) whose
   heading-invariant features of the polar grid of heights join the NetVLAD vectors in the
   head (docs/training.md: the range image alone did not separate revisits).

Every step treats columns cyclically and alike, so rolling the image by a multiple of
s * 2**scales * (the widest window) columns leaves the descriptor unchanged; other shifts
change it a little (docs/models.md measures how much).
"""

from dataclasses import dataclass

import torch
from torch import nn

from .attention import SelfAttention, TransformerLayer, window_attention
from .bev import BEVBranch, BEVConfig
from .ldr import IMAGE_CHANNELS
from .netvlad import VLADHead
from .wavelet import SUBBANDS, dwt, idwt


@dataclass(frozen=True)
class LPRConfig:
    height: int = 64  # input rows the network is built for (the projection's H)
    stem_channels: tuple[int, ...] = (16, 32, 32)  # one (k x 1) conv per entry, each halving the rows
    stem_kernel: int = 3  # k, odd
    column_stride: int = 4  # s: columns merged into one column of the map
    heads: int = 4  # transformer heads
    ffn_expansion: int = 2  # transformer FFN width over its token width
    mft_heads: tuple[int, ...] = (4, 4, 4)  # attention heads of the MFT block at each scale
    # Window (rows, columns) per sub-band, in wavelet.SUBBANDS order: a square one for LL, a
    # wide one for LH (horizontal edges), a tall one for HL (vertical edges), a small one for
    # HH; as the authors' code. Windows are cut to the height of small maps.
    windows: tuple[tuple[int, int], ...] = ((8, 8), (2, 8), (8, 2), (2, 2))
    clusters: tuple[int, ...] = (
        16,
        8,
        4,
    )  # NetVLAD clusters at each scale; its length is the number of scales
    descriptor_size: int = 256
    # Ablation switches (train.py --ablate): False removes the component.
    mft: bool = True  # the MFT blocks (without them each scale goes to the head as it is)
    wpn: bool = True  # the wavelet pyramid (without it one NetVLAD on the finest scale)
    bev: bool = True  # the bird's-eye branch (a departure from the paper)
    range: bool = True  # the paper's range-image branch (steps 1-4); False leaves the bird's eye alone
    bev_config: BEVConfig = BEVConfig()  # its geometry: the projection's, set by the trainer

    @property
    def rows(self) -> int:
        """Rows of the map the stem leaves."""
        return self.height // 2 ** len(self.stem_channels)

    def __post_init__(self):
        if isinstance(self.bev_config, dict):  # read back from a checkpoint or a manifest
            bev = {k: tuple(v) if isinstance(v, list) else v for k, v in self.bev_config.items()}
            object.__setattr__(self, "bev_config", BEVConfig(**bev))
        if not (self.range or self.bev):
            raise ValueError("LPRConfig: an LPR needs the range branch, the bird's-eye branch or both")
        if self.stem_kernel % 2 == 0:
            raise ValueError("LPRConfig.stem_kernel must be odd")
        if len(self.windows) != len(SUBBANDS):
            raise ValueError(f"LPRConfig.windows needs one window per sub-band ({', '.join(SUBBANDS)})")
        if len(self.mft_heads) != len(self.clusters):
            raise ValueError("LPRConfig.mft_heads and clusters need one entry per scale")
        # Each scale halves the map and its MFT halves it again: the last needs 2 rows.
        if self.height % 2 ** len(self.stem_channels) or self.rows % 2 ** len(self.clusters):
            raise ValueError(
                f"{self.height} rows through {len(self.stem_channels)} stem halvings leave {self.rows}, "
                f"too few for {len(self.clusters)} wavelet scales"
            )


class ColumnStem(nn.Sequential):
    """(k x 1) convolutions striding only down the rows, each followed by GELU: every column
    is processed alone, so rolling the image's columns rolls the output alike.

    He initialisation, zero biases: there is no normalisation between the layers (it would
    make a descriptor depend on its batch, or cost passes over the map), and with PyTorch's
    default initialisation the signal shrinks layer by layer; after OverlapTransformer's
    11 layers only the biases remained and every scan had the same descriptor.
    """

    def __init__(self, in_channels: int, channels: tuple[int, ...], strides: tuple[int, ...], kernel: int):
        layers = []
        for out, stride in zip(channels, strides, strict=True):
            conv = nn.Conv2d(in_channels, out, (kernel, 1), stride=(stride, 1), padding=(kernel // 2, 0))
            nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
            nn.init.zeros_(conv.bias)
            layers += [conv, nn.GELU()]
            in_channels = out
        super().__init__(*layers)


def columns_to_tokens(x: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) -> (B, W, H * C): one token per column."""
    b, c, h, w = x.shape
    return x.permute(0, 3, 2, 1).reshape(b, w, h * c)


def tokens_to_columns(tokens: torch.Tensor, channels: int) -> torch.Tensor:
    """The inverse of `columns_to_tokens`."""
    b, w, hc = tokens.shape
    return tokens.reshape(b, w, hc // channels, channels).permute(0, 3, 2, 1)


class MFT(nn.Module):
    """Multi-frequency transformer block: window attention per Haar sub-band, inverse DWT,
    residual. Each sub-band has its own projections and window shape."""

    def __init__(self, channels: int, heads: int, windows: tuple[tuple[int, int], ...]) -> None:
        super().__init__()
        self.windows = windows
        self.attention = nn.ModuleList(SelfAttention(channels, heads) for _ in SUBBANDS)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        bands = dwt(x)
        mixed = [
            window_attention(bands[:, :, i], attention, window)
            for i, (attention, window) in enumerate(zip(self.attention, self.windows, strict=True))
        ]
        return idwt(torch.stack(mixed, dim=2)) + x


class LPR(nn.Module):
    """The place-recognition network: (B, 2, H, W) -> (B, D) unit vectors, H = config.height."""

    def __init__(self, config: LPRConfig) -> None:
        super().__init__()
        self.config = config
        channels = config.stem_channels[-1]
        scales = (len(config.clusters) if config.wpn else 1) if config.range else 0
        if config.range:
            self.stem = ColumnStem(
                IMAGE_CHANNELS, config.stem_channels, (2,) * len(config.stem_channels), config.stem_kernel
            )
            self.merge = nn.Conv2d(
                channels, channels, (1, config.column_stride), stride=(1, config.column_stride)
            )
            self.transformer = TransformerLayer(config.rows * channels, config.heads, config.ffn_expansion)
        self.mft = nn.ModuleList(
            MFT(channels, heads, config.windows) if config.mft else nn.Identity()
            for heads in config.mft_heads[:scales]
        )
        self.bev = BEVBranch(config.bev_config, config.height) if config.bev else None
        extra = self.bev.features if self.bev is not None else 0
        self.head = VLADHead([(channels, k) for k in config.clusters[:scales]], config.descriptor_size, extra)

    def forward(self, image: torch.Tensor, grid: bool = False, elevation: torch.Tensor | None = None):
        """The descriptors (B, D); with `grid`, (descriptors, the bird's-eye grid or None).
        `elevation`: the (H,) elevations of the image's rows, for the bird's-eye branch
        (`bev.PolarGrid`; default: its configured field's)."""
        if image.shape[-2] != self.config.height:
            raise ValueError(f"this LPR takes {self.config.height}-row images, got {image.shape[-2]} rows")
        scales = []
        if self.config.range:
            x = self.merge(self.stem(image))
            scales.append(tokens_to_columns(self.transformer(columns_to_tokens(x)), x.shape[1]))
            for _ in self.mft[1:]:
                scales.append(dwt(scales[-1])[:, :, 0])  # the LL band is the next, coarser scale
        extra, sectors = self.bev(image, elevation) if self.bev is not None else (None, None)
        descriptor = self.head([mft(s) for mft, s in zip(self.mft, scales, strict=True)], extra)
        return (descriptor, sectors) if grid else descriptor
