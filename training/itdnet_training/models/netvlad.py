"""NetVLAD pooling and the descriptor head built on it (ITDNet's WPN, OverlapTransformer's).

NetVLAD sums each local feature's residuals to learned cluster centres, weighted by a soft
assignment: it ignores where a feature sits, so a column shift of the map does not change
it. The head concatenates one NetVLAD per feature map, projects, normalises, gates
(context gating, Miech et al.) and L2-normalises.
"""

import contextlib

import torch
from torch import nn
from torch.nn import functional as F


class NetVLAD(nn.Module):
    """(B, C, H, W) -> (B, clusters * C), each cluster's sum normalised, then the whole."""

    def __init__(self, channels: int, clusters: int) -> None:
        super().__init__()
        self.assign = nn.Conv2d(channels, clusters, kernel_size=1)
        self.centres = nn.Parameter(torch.randn(clusters, channels) / channels**0.5)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        features = x.flatten(2)  # (B, C, N)
        weights = torch.softmax(self.assign(x).flatten(2), dim=1)  # (B, K, N)
        vlad = weights @ features.transpose(1, 2) - weights.sum(dim=2, keepdim=True) * self.centres
        return F.normalize(F.normalize(vlad, dim=2).flatten(1), dim=1)


class VLADHead(nn.Module):
    """NetVLAD per feature map, concatenated (with `extra` pooled features, if any), Linear,
    LayerNorm, context gating, L2."""

    def __init__(self, maps: list[tuple[int, int]], size: int, extra: int = 0) -> None:
        """`maps`: (channels, clusters) of each input map; `size`: the descriptor's length;
        `extra`: the length of a feature vector pooled elsewhere, joined to the NetVLADs'."""
        super().__init__()
        self.vlads = nn.ModuleList(NetVLAD(channels, clusters) for channels, clusters in maps)
        self.project = nn.Linear(sum(c * k for c, k in maps) + extra, size)
        self.norm = nn.LayerNorm(size)
        self.gate = nn.Linear(size, size)

    def forward(self, maps: list[torch.Tensor], extra: torch.Tensor | None = None) -> torch.Tensor:
        pooled = [vlad(x) for vlad, x in zip(self.vlads, maps, strict=True)]
        pooled = torch.cat(pooled + ([extra] if extra is not None else []), dim=1)
        # The head runs in fp32 under bf16 autocast too: oneDNN's bf16 matmul dies of a
        # floating-point exception (SIGFPE) on OverlapTransformer's 65,536 inputs at batch 24.
        device = pooled.device.type
        with torch.autocast(device, enabled=False) if device in ("cpu", "cuda") else contextlib.nullcontext():
            x = self.norm(self.project(pooled.float()))
            return F.normalize(x * torch.sigmoid(self.gate(x)), dim=1)
