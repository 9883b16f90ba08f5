"""The networks: ITDNet's LDR (restoration) and LPR (recognition), and the
OverlapTransformer baseline; presets sized for serving (`small`), for the paper (`paper`)
and for tests (`tiny`).

`python -m itdnet_training.models.profile` prints each preset's parameters and FLOPs.
"""

from dataclasses import dataclass

from .bev import BEVConfig
from .ldr import LDR, LDRConfig
from .lpr import LPR, LPRConfig
from .ot import OTConfig, OverlapTransformer


@dataclass(frozen=True)
class Preset:
    ldr: LDRConfig
    lpr: LPRConfig


# Real-time CPU serving at 64 x 1024 (docs/models.md has the measurements behind it).
# DDM blocks only at 1/4 and 1/8 resolution: at full and half resolution every pass over the
# map costs the most (ONNX Runtime's CPU provider re-lays out the features around each GELU),
# and one DDM at 1/2 resolution alone doubled the LDR's latency. The FFT mixers gate the
# lowest horizontal frequencies only, 17 bins at every level of a 1024-column scan; the rest
# of the spectrum goes through the residuals.
SERVING_LDR = LDRConfig(
    channels=8,
    blocks=(0, 0, 1, 1),
    kernels=(3, 5, 7, 7),
    fmx_bands=(1 / 32, 1 / 16, 1 / 8, 1 / 4),
    sag_sizes=((2, 16), (4, 32)),
)

PRESETS = {
    # The serving LDR and the paper-shaped LPR (its range branch) with the bird's eye beside it.
    "small": Preset(SERVING_LDR, LPRConfig()),
    # The shipped graphs (docs/training.md): the serving LDR, and an LPR of the bird's-eye
    # branch alone. On the twin the range-image branch did not separate revisits, and on two
    # CPU cores it costs 4.7x the bird's eye per training image (25.8 against 120.2 images/s
    # forward and backward, BENCHMARKS.md): this one trains within a session. Its rings stop
    # at 60 m, which fog empties beyond, and it keeps 16 azimuth frequencies where 8 lost
    # revisits (docs/training.md, recipe C). Its grid of 16 features per sector, compared over
    # shifts, re-ranks the descriptor's shortlist: the alignment search that Scan Context won
    # the revisits of 00 with (docs/training.md, recipe D).
    "bev": Preset(
        SERVING_LDR,
        LPRConfig(range=False, bev_config=BEVConfig(far_m=60.0, rings=15, frequencies=16, grid=16)),
    ),
    # The paper's layout at its size (29.86 M parameters in all): the full spectrum in every
    # FFT mixer, DDM blocks at every level, kernels growing with depth, the authors' windows,
    # heads (16/8/4) and NetVLAD clusters (32/16/4).
    "paper": Preset(
        LDRConfig(
            channels=48,
            blocks=(3, 4, 5, 6),
            kernels=(3, 5, 7, 9),
            fmx_bands=(1.0, 1.0, 1.0, 1.0),
            sag_sizes=((2, 16), (4, 32), (8, 64)),
        ),
        LPRConfig(
            stem_channels=(32, 64, 64), column_stride=1, heads=8, mft_heads=(16, 8, 4), clusters=(32, 16, 4)
        ),
    ),
    # For tests and the CI pipeline: 16 x 64 images, a second's work.
    "tiny": Preset(
        LDRConfig(channels=4, blocks=(1, 0, 0, 1), fmx_bands=(0.5, 1.0, 1.0, 1.0), sag_sizes=((2, 4),)),
        LPRConfig(
            height=16,
            stem_channels=(8,),
            column_stride=1,
            heads=2,
            mft_heads=(2, 2, 2),
            clusters=(4, 2, 2),
            descriptor_size=16,
            bev_config=BEVConfig(rings=8, channels=(4,), frequencies=4),
        ),
    ),
}


def preset(name: str) -> Preset:
    if name not in PRESETS:
        raise ValueError(f"unknown preset '{name}': known presets are {', '.join(PRESETS)}")
    return PRESETS[name]


__all__ = [
    "BEVConfig",
    "LDR",
    "LDRConfig",
    "LPR",
    "LPRConfig",
    "OTConfig",
    "OverlapTransformer",
    "PRESETS",
    "Preset",
    "preset",
]
