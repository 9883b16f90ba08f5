"""OverlapTransformer (Ma et al. 2022), the range-image baseline of the paper's tables.

Written from the facts in `../shared/reference/PEERS.md`, not from its code: range channel
only; column convolutions whose vertical strides collapse the rows to one and keep every
column (128 channels); a 1 x 1 convolution to 256; one transformer layer over the columns
(width 256, 4 heads, FFN 1024, no positional encoding); its output concatenated with its
input (512) and a 1 x 1 convolution to 1024; NetVLAD with 64 clusters, a linear projection,
context gating, L2: a 256-d descriptor, unchanged by column rolls.

One change: LayerNorm before the gating where OverlapTransformer has BatchNorm, so that,
as for our LPR, no descriptor ever depends on the rest of its batch.
"""

from dataclasses import dataclass

import torch
from torch import nn

from .attention import TransformerLayer
from .lpr import ColumnStem, columns_to_tokens, tokens_to_columns
from .netvlad import VLADHead


@dataclass(frozen=True)
class OTConfig:
    height: int = 64  # input rows; the stem's strides must bring them to one
    stem_channels: tuple[int, ...] = (16, 32, 64, 64, 128, 128, 128, 128, 128, 128, 128)
    stem_strides: tuple[int, ...] = (1, 2, 2, 2, 2, 2, 2, 1, 1, 1, 1)  # 64 rows -> 1
    stem_kernel: int = 3
    dim: int = 256  # transformer width
    heads: int = 4
    ffn_expansion: int = 4  # FFN 1024
    vlad_channels: int = 1024
    clusters: int = 64
    descriptor_size: int = 256

    def __post_init__(self):
        rows = self.height
        for stride in self.stem_strides:
            rows = (rows - 1) // stride + 1
        if rows != 1:
            raise ValueError(f"OTConfig: the stem's strides bring {self.height} rows to {rows}, not 1")


class OverlapTransformer(nn.Module):
    """(B, C, H, W) range images (only channel 0, range, is used) -> (B, D) unit vectors."""

    def __init__(self, config: OTConfig) -> None:
        super().__init__()
        self.config = config
        self.stem = ColumnStem(1, config.stem_channels, config.stem_strides, config.stem_kernel)
        self.widen = nn.Conv2d(config.stem_channels[-1], config.dim, kernel_size=1)
        self.transformer = TransformerLayer(config.dim, config.heads, config.ffn_expansion)
        self.expand = nn.Conv2d(2 * config.dim, config.vlad_channels, kernel_size=1)
        self.head = VLADHead([(config.vlad_channels, config.clusters)], config.descriptor_size)

    def forward(self, image: torch.Tensor, grid: bool = False):
        """The descriptors (B, D); with `grid`, (descriptors, None): OT has no grid (as LPR)."""
        if image.shape[-2] != self.config.height:
            raise ValueError(
                f"this OverlapTransformer takes {self.config.height}-row images, got {image.shape[-2]}"
            )
        x = self.widen(self.stem(image[:, :1]))  # (B, 256, 1, W)
        context = tokens_to_columns(self.transformer(columns_to_tokens(x)), x.shape[1])
        descriptor = self.head([self.expand(torch.cat([context, x], dim=1))])
        return (descriptor, None) if grid else descriptor
