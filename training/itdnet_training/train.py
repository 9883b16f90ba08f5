"""Training ITDNet in four modes, one straight loop (in the manner of nanoGPT).

    python -m itdnet_training.train --clean=DIR --degraded=DIR [--key=value ...]
    torchrun --standalone --nproc_per_node=2 -m itdnet_training.train ...       one machine, DDP
    torchrun --nnodes=N --node_rank=R --master_addr=HOST --master_port=PORT \\
        --nproc_per_node=G -m itdnet_training.train ...                          several machines

`--key=value` overrides a `TrainConfig` default; the value must parse as the default's
type and unknown keys are errors. DDP switches on when the launcher sets RANK: each
process draws its own samples (seed + rank), only rank 0 evaluates, logs and saves.

Modes (epochs count from 0):
- direct: every epoch trains the LPR, on degraded queries against clean scans; no LDR.
- separate: even epochs train the LDR on L_REC alone, odd epochs the LPR alone on clean
  scans; they meet only at evaluation (LPR(LDR(degraded)) against LPR(clean)).
  With `ldr_from`, the LDR is that run's, frozen, and every epoch trains the
  LPR: ITDNet-D paired with another LPR (the paper's "OT + ITDNet-D").
- union: the paper's Algorithm 1: even epochs train the LDR on L_REC + lambda L_LTD with the
  LPR frozen, odd epochs the LPR on restored queries (the frozen LDR's output) against clean
  scans. With `ldr_from`, the LDR is that run's, frozen, and every epoch trains the LPR
  behind it (a `restore` run's removal LDR, with a new LPR, or with `graphs_from` the
  export's).
- restore: every epoch trains the LDR (on L_REC + task_weight x L_LTD, or as a removal LDR,
  `ldr_removal`, on which returns are weather) for the trained LPR of an export, frozen:
  `graphs_from` reads both networks' weights from its graphs by name, which the shipped `bev`
  graphs hold for every weight (an export that stored identical weights once is refused,
  naming them). The LPR, and so every map it described, is unchanged; validation adds the
  map's distance from each restored scan, and from each scan as it came, to its clean scan.

Every epoch ends with a validation on `val_sequence` (R@1, R@5, R@1%, F1max; SSIM and FSS
when there is an LDR) written to `out/metrics.csv`, `out/history.json` and `out/curves.png`, and a checkpoint
`out/ckpt.pt` (models, optimisers, model configs, counters, best R@1, config, history);
`--resume=True` continues it: a resumed run's config is the checkpoint's, with the command
line's overrides; its architecture and mode (`RESUMED`) cannot be overridden (another value
is refused). A new run into a folder that holds a checkpoint is refused: resume it, or train
into another folder.

Options that name one of a few things (`CHOICES`: --preset, --mode, --ltd, ...) are
checked when the config is made, before any data is read.
"""

import csv
import dataclasses
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import numpy_helper
from torch import distributed as dist
from torch import nn
from torch.nn import functional as F
from torch.nn.parallel import DistributedDataParallel
from tqdm import tqdm

from . import losses, metrics, plots, precision
from .data import ImageCache, Places, Split, crop_pair
from .datasets import ADAPTERS, DatasetError, open_sequence
from .models import LDR, LPR, PRESETS, LDRConfig, LPRConfig, OTConfig, OverlapTransformer
from .models.bev import shift_similarity
from .projection import EMPTY, Projection
from .projection import PRESETS as SENSORS

# The place-recognition networks a run can train: (module, its config).
LPR_MODELS = {"itdnet": (LPR, LPRConfig), "ot": (OverlapTransformer, OTConfig)}

# The components `ablate` can switch off, and the network of each.
ABLATIONS = {"fmx": "ldr", "sag": "ldr", "mft": "lpr", "wpn": "lpr", "bev": "lpr", "range": "lpr"}

# The options that name one of a few things, and those things (`ablate` names any number
# of them, comma-separated).
CHOICES = {
    "dataset": ADAPTERS,
    "sensor": SENSORS,
    "preset": PRESETS,
    "lpr_model": LPR_MODELS,
    "ablate": ABLATIONS,
    "mode": ("direct", "separate", "union", "restore"),
    "lpr_loss": ("ms", "triplet"),
    "ltd": ("kl", "l2"),
    "precision": ("auto", "fp32", "bf16"),
}

# What a resumed run takes from its checkpoint: the networks' architecture, the images
# they take, and which module each epoch trains.
RESUMED = ("mode", "ldr_from", "preset", "lpr_model", "ablate", "sensor", "rows", "columns")
RESUMED += ("bev_span", "bev_rings", "bev_frequencies", "bev_grid", "bev_phase", "ldr_removal")

# Options that count something there must be at least one of.
COUNTS = ("stride", "val_stride", "epochs", "steps", "batch")

# A return farther than this from the clean scan's at its pixel (or where the clean scan has
# none) is the weather's: what a removal LDR learns to drop.
WEATHER_M = 1.0


class ConfigError(ValueError):
    """An override names no field, its value does not parse as the field's type or is not
    one of the field's choices, or a resumed run contradicts its checkpoint."""


@dataclass
class TrainConfig:
    # data
    dataset: str = "kitti"  # adapter (datasets.ADAPTERS)
    clean: str = "data/kitti"  # tree of clean scans: the database, the LDR's targets; several
    # worlds (twins of other seeds) comma-separated, the first holding the validation sequence
    degraded: str = ""  # weather-degraded trees, comma-separated, same frames as clean ("" = clean);
    # with several clean trees, one group per tree, the groups separated by ";"
    val_degraded: str = ""  # the validation sequence's degraded tree ("" = the first of `degraded`)
    train_sequences: str = "03,04,05,06,08,09,10"  # the paper's Weather-KITTI training split
    val_sequence: str = "07"  # "" skips validation
    sensor: str = "hdl64"  # projection preset
    rows: int = 0  # image rows, 0 = the sensor's (fewer rows and columns train faster)
    columns: int = 0  # image columns, 0 = the sensor's
    stride: int = 1  # every stride-th frame of each sequence
    val_stride: int = 1  # every val_stride-th frame of the validation sequence
    cache: str = ""  # folder for projected range images, kept across runs ("" = memory only)
    workers: int = 0  # processes projecting every image before training (0 = lazily, in the loop)
    pos_m: float = 10.0  # positives within (the authors' KITTI threshold)
    neg_m: float = 50.0  # negatives beyond
    revisit_share: float = 0.5  # LPR places drawn among the frames that have a revisit
    far_loss: float = 0.0  # share of revisit views whose returns beyond a random range are cut
    far_loss_m: float = 40.0  # the nearest such cut, metres (fog empties the far rings first)
    hard_negatives: bool = True  # half the places: the nearest far frames in descriptor space
    crop_rows: int = 0  # LDR crops; 0 = all rows (L_LTD's LPR needs every row)
    crop_columns: int = 512  # a multiple of the LPR's column period (256 for small)
    eval_radius: float = 5.0  # a true match, metres
    exclude_recent: int = 50  # validation: frames a query may not match (in the tree's frames:
    # the protocol's 50 source frames are 25 of a twin rendered at stride 2)
    revisit_gap: int = 13  # training: a positive more frames away than this is a revisit (stride 4)
    # model
    preset: str = "small"
    lpr_model: str = "itdnet"  # itdnet (the preset's LPR) | ot (the OverlapTransformer baseline)
    ablate: str = ""  # components switched off, comma-separated: fmx, sag (LDR), mft, wpn (LPR)
    bev_span: str = ""  # the bird's-eye rings, "NEAR:FAR" metres ("" = the preset's)
    bev_rings: int = 0  # their number (0 = the preset's)
    bev_frequencies: int = 0  # azimuth DFT bins kept (0 = the preset's)
    bev_phase: bool = False  # the rings' cross-spectrum, keeping their relative phase (False = the preset's)
    bev_grid: int = 0  # features per sector of the grid compared over shifts (0 = the preset's)
    ldr_from: str = ""  # separate, union: a checkpoint whose LDR is used, frozen (every epoch trains the LPR)
    graphs_from: str = ""  # an export folder (manifest.json and graphs): its weights start both networks
    ldr_removal: bool = False  # the LDR drops the returns it takes for weather, keeping the rest as measured
    # optimisation
    mode: str = "union"  # direct | separate | union | restore
    epochs: int = 20
    steps: int = 200  # steps per epoch
    batch: int = 16  # places x 3 views (LPR epochs) or crop pairs (LDR epochs) per step and process
    lpr_loss: str = "ms"  # ms (multi-similarity, all pairs) | triplet (the paper's, hardest pairs)
    clean_share: float = 0.25  # LDR crops whose input is the clean scan: restoration leaves it be
    lr_ldr: float = 2e-4
    lr_lpr: float = 1e-4
    min_lr: float = 1e-6  # cosine decay to this over each module's steps
    weight_decay: float = 0.01
    margin: float = 0.5  # the triplet loss's
    ltd: str = "kl"  # L_LTD: kl | l2
    temperature: float = 1.0
    warmup_epochs: int = 30  # lambda = warmup_weight before, task_weight after
    warmup_weight: float = 0.01
    task_weight: float = 0.1
    # system
    device: str = "cpu"
    precision: str = "auto"  # auto (bf16 where the CPU has it and it measures faster) | fp32 | bf16
    seed: int = 0
    out: str = "out/train"
    resume: bool = False

    def __post_init__(self):
        """Refuses a value that is not one of its option's `CHOICES`."""
        for key, accepted in CHOICES.items():
            value = getattr(self, key)
            names = [n for n in value.split(",") if n] if key == "ablate" else [value]
            for name in names:
                if name not in accepted:
                    raise ConfigError(f"--{key}={name}: not one of {', '.join(accepted)}")
        for key in COUNTS:
            if getattr(self, key) < 1:
                raise ConfigError(f"--{key}={getattr(self, key)}: at least 1")


def parse_overrides(config: TrainConfig, args: list[str]) -> TrainConfig:
    """`--key=value` arguments applied to `config`, each checked against the default's type."""
    fields = {f.name: f for f in dataclasses.fields(config)}
    changes = {}
    for arg in args:
        key, sep, value = arg.removeprefix("--").partition("=")
        if not arg.startswith("--") or not sep:
            raise ConfigError(f"'{arg}': overrides are --key=value")
        if key not in fields:
            raise ConfigError(f"unknown config key '{key}'")
        kind = type(getattr(config, key))
        if kind is bool:
            if value not in ("True", "False"):
                raise ConfigError(f"--{key} is True or False, got '{value}'")
            changes[key] = value == "True"
        else:
            try:
                changes[key] = kind(value)
            except ValueError:
                raise ConfigError(f"--{key} is a {kind.__name__}, got '{value}'") from None
    return dataclasses.replace(config, **changes)


def command_line_config(args: list[str]) -> TrainConfig:
    """The config of the command line's overrides; resuming, the checkpoint's config with
    the overrides (a field the checkpoint predates takes its default)."""
    config = parse_overrides(TrainConfig(), args)
    if not config.resume:
        return config
    checkpoint = Path(config.out) / "ckpt.pt"
    if not checkpoint.is_file():
        raise ConfigError(f"--resume=True: no checkpoint at {checkpoint}")
    saved = torch.load(checkpoint, map_location="cpu")["config"]
    known = {f.name for f in dataclasses.fields(TrainConfig)}
    return parse_overrides(TrainConfig(**{k: v for k, v in saved.items() if k in known}), args)


def cosine_lr(step: int, total: int, lr: float, min_lr: float) -> float:
    """Cosine decay from lr at step 0 to min_lr at `total`."""
    return min_lr + 0.5 * (lr - min_lr) * (1 + math.cos(math.pi * min(step / max(total, 1), 1.0)))


# The modes that take a trained LDR (`ldr_from`) and train only the LPR behind it.
LDR_GIVEN_MODES = ("separate", "union")


def epoch_kind(mode: str, epoch: int, ldr_given: bool = False) -> str:
    """Which module an epoch trains: "ldr" or "lpr" (always the LPR when the LDR is given)."""
    if mode == "direct" or (mode in LDR_GIVEN_MODES and ldr_given):
        return "lpr"
    if mode == "restore":
        return "ldr"
    if mode in ("separate", "union"):
        return "ldr" if epoch % 2 == 0 else "lpr"
    raise ConfigError(f"unknown mode '{mode}': known modes are {', '.join(CHOICES['mode'])}")


def tensor(arrays: list[np.ndarray], device: str) -> torch.Tensor:
    return torch.from_numpy(np.stack(arrays)).to(device)


def lpr_step(lpr, ldr, places: Places, config: TrainConfig, rng: np.random.Generator) -> torch.Tensor:
    """The LPR's loss over all pairs of one batch of places: degraded views as they are
    (direct), restored by the frozen LDR (union) or clean (separate); the others clean."""
    views = places.draw(rng, config.batch)
    degraded = config.mode != "separate"
    arrays = [places.splits[v.split].image(v.index, v.degraded and degraded) for v in views]
    projection = places.splits[0].projection
    for n in range(2, len(arrays), 3):  # every place's third view, its clean positive
        if rng.random() < config.far_loss:
            cut = rng.uniform(config.far_loss_m, projection.r_max)
            arrays[n] = without_far(arrays[n], cut, projection.r_max)
    images = tensor(arrays, config.device)
    if config.mode == "union":
        queries = [n for n, v in enumerate(views) if v.degraded]
        with torch.no_grad():
            images[queries] = ldr(images[queries]).to(images.dtype)
    positive, negative = (torch.from_numpy(m).to(config.device) for m in places.pairs(views))
    d, grid = lpr(images, grid=True)
    d = d.float()
    if config.lpr_loss == "triplet":
        return losses.triplet_loss(d, positive, negative, config.margin)
    loss = losses.multi_similarity_loss(d @ d.T, positive, negative)
    if grid is not None:  # the grid, as the service re-ranks with it
        loss = loss + losses.multi_similarity_loss(shift_similarity(grid, grid), positive, negative)
    return loss


def without_far(image: np.ndarray, metres: float, r_max: float) -> np.ndarray:
    """A copy of a range image with the returns beyond `metres` empty: what fog takes first
    (docs/training.md), so that the LPR learns not to lean on the far rings."""
    far = image[0] * r_max > metres
    return np.where(far[None], EMPTY, image)


def worlds(config: TrainConfig) -> list[tuple[str, list[str]]]:
    """(clean tree, its degraded trees) per world of `config.clean` and `config.degraded`."""
    cleans = config.clean.split(",")
    groups = config.degraded.split(";") if config.degraded else [""] * len(cleans)
    if len(groups) != len(cleans):
        raise ConfigError(
            f"--degraded has {len(groups)} groups of trees for {len(cleans)} clean trees: "
            "give one group per clean tree, separated by ';'"
        )
    return [(c, group.split(",") if group else [c]) for c, group in zip(cleans, groups, strict=True)]


def nearest_frames(lpr, places: Places, config: TrainConfig, count: int = 10) -> list[np.ndarray]:
    """Per split, every frame's `count` nearest frames of the split by the descriptors of
    their clean scans (splits of one sequence share them)."""
    by_sequence: dict[str, np.ndarray] = {}
    result = []
    for split in places.splits:
        key = str(split.clean.directory)
        if key not in by_sequence:
            d = np.stack(apply(lpr, [split.image(i, False) for i in range(len(split))], config.device, 64))
            gaps = -d @ d.T
            np.fill_diagonal(gaps, np.inf)
            by_sequence[key] = np.argsort(gaps, axis=1)[:, :count]
        result.append(by_sequence[key])
    return result


def weather_returns(degraded: torch.Tensor, clean: torch.Tensor, r_max: float) -> torch.Tensor:
    """(B, 1, H, W): the degraded images' returns that are not the clean scene's (`WEATHER_M`)."""
    valid = degraded[:, :1] > 0
    moved = (degraded[:, :1] - clean[:, :1]).abs() * r_max > WEATHER_M
    return valid & ((clean[:, :1] <= 0) | moved)


def ldr_step(ldr, lpr, splits: list[Split], config: TrainConfig, weight: float, rng) -> torch.Tensor:
    """L_REC (+ weight x L_LTD through the frozen `lpr` in union) of one batch of crops; a
    `clean_share` of them restore a clean scan, which must come out as it went in. A removal
    LDR learns instead which returns are weather: binary cross-entropy over the returns."""
    rows = config.crop_rows or splits[0].projection.height
    pairs = []
    for _ in range(config.batch):
        split = splits[rng.integers(len(splits))]
        i = rng.integers(len(split))
        source = split.image(i, rng.random() >= config.clean_share)
        pairs.append(crop_pair(source, split.image(i, False), rows, config.crop_columns, rng))
    degraded, clean = (tensor(list(images), config.device) for images in zip(*pairs, strict=True))
    if config.ldr_removal:
        returns = degraded[:, :1] > 0
        weather = weather_returns(degraded, clean, splits[0].projection.r_max)
        logits = ldr(degraded, logits=True).float()
        return F.binary_cross_entropy_with_logits(logits[returns], weather[returns].float())
    restored = ldr(degraded)
    loss = losses.reconstruction_loss(restored, clean)
    if config.mode in ("union", "restore"):
        loss = loss + weight * losses.task_loss(lpr, restored, clean, config.ltd, config.temperature)
    return loss


def apply(model, images: list[np.ndarray], device: str, batch: int = 16) -> list[np.ndarray]:
    """`model` over `images` in batches, without gradients."""
    with torch.no_grad():
        return [
            y.cpu().numpy()
            for k in range(0, len(images), batch)
            for y in model(tensor(images[k : k + batch], device))
        ]


def describe(
    lpr, images: list[np.ndarray], device: str, batch: int = 16
) -> tuple[np.ndarray, np.ndarray | None]:
    """The LPR's descriptors of `images` (N, D), and its grids (N, G, S) where it has them."""
    with torch.no_grad():
        outputs = [
            lpr(tensor(images[k : k + batch], device), grid=True) for k in range(0, len(images), batch)
        ]
    descriptors = np.concatenate([d.float().cpu().numpy() for d, _ in outputs])
    has_grid = outputs[0][1] is not None
    return descriptors, np.concatenate([g.float().cpu().numpy() for _, g in outputs]) if has_grid else None


def evaluate(ldr, lpr, split: Split, config: TrainConfig) -> dict:
    """Place recognition of the degraded (or restored) scans against the clean ones, the
    paper's protocol; SSIM and FSS of the restorations."""
    clean = [split.image(i, False) for i in range(len(split))]
    degraded = [split.image(i, True) for i in range(len(split))]
    queries = apply(ldr, degraded, config.device) if ldr is not None else degraded
    database, database_grids = describe(lpr, clean, config.device)
    described, query_grids = describe(lpr, queries, config.device)
    eligible, truth = metrics.protocol(
        split.positions, split.positions, config.eval_radius, config.exclude_recent, frames=split.frames
    )
    grids = None if database_grids is None else (query_grids, database_grids)
    result = metrics.place_recognition(described, database, eligible, truth, grids=grids)
    result["participation_ratio"] = metrics.participation_ratio(database)
    result.update(metrics.separation(described, database, eligible, truth))
    if ldr is not None:
        result["ssim"] = metrics.ssim(np.stack(queries), np.stack(clean))
        result["fss"] = metrics.fss(described, database)
        # Whether restoring brings a scan nearer its clean self than it came (the map's distance).
        as_sent, as_sent_grids = describe(lpr, degraded, config.device)
        result["to_clean_restored"] = metrics.to_clean(described, database, query_grids, database_grids)
        result["to_clean_as_sent"] = metrics.to_clean(as_sent, database, as_sent_grids, database_grids)
        if ldr.config.removal:
            degraded_t, clean_t, restored_t = (tensor(x, "cpu") for x in (degraded, clean, queries))
            weather = weather_returns(degraded_t, clean_t, split.projection.r_max)
            came = degraded_t[:, :1] > 0
            removed = came & (restored_t[:, :1] <= 0)
            result["removed_weather"] = float((removed & weather).sum() / weather.sum().clamp(min=1))
            result["removed_scene"] = float((removed & ~weather).sum() / (came & ~weather).sum().clamp(min=1))
    return result


def projection_of(config: TrainConfig) -> Projection:
    """The sensor's projection at the configured image size."""
    projection = Projection.preset(config.sensor)
    return dataclasses.replace(
        projection, height=config.rows or projection.height, width=config.columns or projection.width
    )


def ablated(config: TrainConfig, network: str, model_config):
    """`model_config` with the components `config.ablate` names for `network` switched off."""
    names = [n for n in config.ablate.split(",") if n]
    return dataclasses.replace(model_config, **{n: False for n in names if ABLATIONS[n] == network})


def lpr_config_of(config: TrainConfig, projection: Projection):
    """The configuration of a new run's LPR: the preset's, or the baseline's, for the
    projection's rows (and, for the bird's-eye branch, its geometry)."""
    height = projection.height
    if config.lpr_model == "ot":
        if any(ABLATIONS.get(n) == "lpr" for n in config.ablate.split(",")):
            raise ConfigError(f"--ablate={config.ablate}: mft and wpn are ITDNet's LPR components, not OT's")
        return OTConfig(height=height)
    preset = PRESETS[config.preset].lpr
    changes = {}
    if config.bev_span:
        try:
            changes["near_m"], changes["far_m"] = map(float, config.bev_span.split(":"))
        except ValueError:
            raise ConfigError(f"--bev_span={config.bev_span}: NEAR:FAR in metres, e.g. 16:60") from None
    if config.bev_rings:
        changes["rings"] = config.bev_rings
    if config.bev_frequencies:
        changes["frequencies"] = config.bev_frequencies
    if config.bev_phase:
        changes["phase"] = True
    if config.bev_grid:
        changes["grid"] = config.bev_grid
    geometry = dataclasses.replace(
        preset.bev_config,
        fov_up_deg=projection.fov_up_deg,
        fov_down_deg=projection.fov_down_deg,
        r_max=projection.r_max,
        **changes,
    )
    return ablated(config, "lpr", dataclasses.replace(preset, height=height, bev_config=geometry))


def build_lpr(config: TrainConfig, args: dict) -> nn.Module:
    """The LPR of `config.lpr_model` from its saved configuration."""
    model, model_config = LPR_MODELS[config.lpr_model]
    return model(model_config(**args))


def load_graphs(folder: str | Path) -> tuple[dict, dict]:
    """An export's network configurations ({"ldr": ..., "lpr": ...}, from its manifest) and
    the weights in its graphs ({"ldr": state, "lpr": state}; no "ldr" from a direct-mode
    export) under the names the exporter gives them, the networks' own (the LPR's under
    "lpr."): an export that stores every weight by name, as the shipped graphs do, can be
    trained further without its checkpoint."""
    folder = Path(folder)
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
        configs, graphs = manifest["config"], manifest["graphs"]
    except (OSError, ValueError, KeyError) as e:
        raise ConfigError(f"--graphs_from={folder}: not an export with its networks' config ({e})") from None
    states = {}
    for name, prefix in (("ldr", ""), ("lpr", "lpr.")):
        if name not in graphs:  # a direct-mode export has no LDR
            continue
        graph = onnx.load(folder / graphs[name]["file"]).graph
        states[name] = {
            i.name.removeprefix(prefix): torch.from_numpy(numpy_helper.to_array(i).copy())
            for i in graph.initializer
        }
    return configs, states


def load_weights(module: nn.Module, weights: dict, origin: str) -> None:
    """`module`'s parameters and buffers from `weights`, which may hold other tensors too."""
    missing = [k for k in module.state_dict() if k not in weights]
    if missing:
        raise ConfigError(f"{origin}: no weights for {', '.join(missing[:5])}")
    module.load_state_dict({k: weights[k] for k in module.state_dict()})


def load_checkpoint(path: str | Path) -> tuple[LDR | None, nn.Module, TrainConfig]:
    """The trained models of a checkpoint (no LDR from a direct run) and its config."""
    checkpoint = torch.load(path, map_location="cpu")
    config = TrainConfig(**checkpoint["config"])
    lpr = build_lpr(config, checkpoint["model_args"]["lpr"])
    lpr.load_state_dict(checkpoint["lpr"])
    ldr = None
    if checkpoint["ldr"] is not None:
        ldr = LDR(LDRConfig(**checkpoint["model_args"]["ldr"]))
        ldr.load_state_dict(checkpoint["ldr"])
    return ldr, lpr, config


def run(config: TrainConfig) -> list[dict]:
    """Trains as `config` says; returns the history of per-epoch records (rank 0's)."""
    ddp = "RANK" in os.environ
    if ddp:
        dist.init_process_group(backend="nccl" if config.device.startswith("cuda") else "gloo")
        rank = dist.get_rank()
        if config.device.startswith("cuda"):
            config = dataclasses.replace(config, device=f"cuda:{int(os.environ['LOCAL_RANK'])}")
    else:
        rank = 0
    master = rank == 0
    out = Path(config.out)
    torch.manual_seed(config.seed + rank)
    rng = np.random.default_rng(config.seed + rank)

    if not config.resume and (out / "ckpt.pt").exists():
        raise ConfigError(f"--out={out} holds a checkpoint: resume it (--resume=True) or train elsewhere")
    checkpoint = torch.load(out / "ckpt.pt", map_location=config.device) if config.resume else None
    if checkpoint:
        for key in RESUMED:
            # An option newer than the checkpoint was trained at its default.
            saved = checkpoint["config"].get(key, TrainConfig.__dataclass_fields__[key].default)
            if getattr(config, key) != saved:
                raise ConfigError(
                    f"--{key}={getattr(config, key)}: the checkpoint {out / 'ckpt.pt'} was trained "
                    f"with {key}={saved} (resume it without --{key})"
                )
    given = None
    graphs = load_graphs(config.graphs_from) if config.graphs_from and not checkpoint else None
    if config.mode == "restore" and not (graphs or checkpoint):
        raise ConfigError("--mode=restore fine-tunes the LDR for a trained LPR: give --graphs_from=EXPORT")
    if config.ldr_from:
        if config.mode not in LDR_GIVEN_MODES:
            raise ConfigError(
                f"--ldr_from pairs a trained LDR in separate or union mode, not in {config.mode}"
            )
        given = torch.load(config.ldr_from, map_location=config.device)
        if given["ldr"] is None:
            raise ConfigError(f"--ldr_from {config.ldr_from}: the checkpoint has no LDR (a direct run)")

    projection = projection_of(config)
    trees = worlds(config)
    images = ImageCache(projection, config.cache)

    def split(clean_root: str, sequence: str, degraded_root: str, stride: int) -> Split:
        clean = open_sequence(config.dataset, clean_root, sequence)
        degraded = open_sequence(config.dataset, degraded_root, sequence)
        return Split(clean, degraded, images, stride)

    sequences = config.train_sequences.split(",")
    splits = [split(c, s, root, config.stride) for c, roots in trees for root in roots for s in sequences]
    first_clean, first_degraded = trees[0]
    val_root = config.val_degraded or first_degraded[0]
    val = None
    if config.val_sequence:
        val = split(first_clean, config.val_sequence, val_root, config.val_stride)
    places = Places(splits, config.pos_m, config.neg_m, config.revisit_gap, config.revisit_share)
    if config.workers:
        images.warm([scan for s in [*splits, *([val] if val else [])] for scan in s.scans()], config.workers)

    if checkpoint:
        # The architecture is the checkpoint's, as its preset and ablations made it then.
        ldr_config = LDRConfig(**checkpoint["model_args"]["ldr"])
        lpr_args = checkpoint["model_args"]["lpr"]
    else:
        ldr_config = ablated(config, "ldr", PRESETS[config.preset].ldr)
        lpr_args = dataclasses.asdict(lpr_config_of(config, projection))
        if graphs:
            lpr_args = graphs[0]["lpr"]
            if "bev_config" in lpr_args:  # its bird's-eye branch reads this run's rows
                geometry = {k: getattr(projection, k) for k in ("fov_up_deg", "fov_down_deg", "r_max")}
                lpr_args = {**lpr_args, "bev_config": {**lpr_args["bev_config"], **geometry}}
            if "ldr" in graphs[1]:  # else the preset's LDR, as a direct-mode export has none
                ldr_config = LDRConfig(**graphs[0]["ldr"])
        ldr_config = dataclasses.replace(ldr_config, removal=config.ldr_removal)
        if given:  # the given LDR, as it was trained
            ldr_config = LDRConfig(**given["model_args"]["ldr"])
    uses_ldr = config.mode != "direct"
    # The LDR first: the order of initialisation is the seed's contract (tests rebuild it).
    ldr = LDR(ldr_config).to(config.device) if uses_ldr else None
    lpr = build_lpr(config, lpr_args).to(config.device)
    ldr_given = given is not None
    if ldr_given and not checkpoint:
        ldr.load_state_dict(given["ldr"])
    if graphs:
        load_weights(lpr, graphs[1]["lpr"], f"--graphs_from={config.graphs_from}")
        # A removal LDR where the graphs hold a restoring one starts anew; a given one is kept.
        same = ldr is not None and "ldr" in graphs[1] and ldr_config == LDRConfig(**graphs[0]["ldr"])
        if same and not ldr_given:
            load_weights(ldr, graphs[1]["ldr"], f"--graphs_from={config.graphs_from}")
    lpr_config = lpr.config
    ldr_optimiser = (
        torch.optim.AdamW(ldr.parameters(), config.lr_ldr, weight_decay=config.weight_decay) if ldr else None
    )
    lpr_optimiser = torch.optim.AdamW(lpr.parameters(), config.lr_lpr, weight_decay=config.weight_decay)
    start, counters, best, history = 0, {"ldr": 0, "lpr": 0}, -1.0, []
    if checkpoint:
        lpr.load_state_dict(checkpoint["lpr"])
        lpr_optimiser.load_state_dict(checkpoint["lpr_optimizer"])
        if ldr:
            ldr.load_state_dict(checkpoint["ldr"])
            ldr_optimiser.load_state_dict(checkpoint["ldr_optimizer"])
        start, counters = checkpoint["epoch"] + 1, checkpoint["steps"]
        best, history = checkpoint["best_recall"], checkpoint["history"]
    trained = {"ldr": ldr, "lpr": lpr}
    wrapped = {k: DistributedDataParallel(m) if ddp and m is not None else m for k, m in trained.items()}
    optimisers = {"ldr": ldr_optimiser, "lpr": lpr_optimiser}
    rates = {"ldr": config.lr_ldr, "lpr": config.lr_lpr}
    totals = {
        k: config.steps * sum(epoch_kind(config.mode, e, ldr_given) == k for e in range(config.epochs))
        for k in trained
    }
    if master:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2) + "\n")

    def trial_step(bf16: bool) -> None:  # one LPR step's forward and backward (LDR's in restore), for timing
        kind, trial_rng = ("ldr" if config.mode == "restore" else "lpr"), np.random.default_rng(config.seed)
        with torch.autocast(config.device.split(":")[0], dtype=torch.bfloat16, enabled=bf16):
            if kind == "lpr":
                loss = lpr_step(lpr, ldr, places, config, trial_rng)
            else:
                loss = ldr_step(ldr, losses.freeze(lpr), splits, config, config.task_weight, trial_rng)
        loss.backward()
        trained[kind].zero_grad(set_to_none=True)

    chosen, why = precision.choose(config.precision, config.device, trial_step)
    if master:
        print(json.dumps({"precision": chosen, "why": why}), flush=True)

    for epoch in range(start, config.epochs):
        kind = epoch_kind(config.mode, epoch, ldr_given)
        other = "lpr" if kind == "ldr" else "ldr"
        # The module this epoch trains learns; the other one is frozen (and, in union, used).
        trained[kind].requires_grad_(True).train()
        if trained[other] is not None:
            losses.freeze(trained[other])
        if kind == "lpr" and config.hard_negatives:
            lpr.eval()
            places.remember_neighbours(nearest_frames(lpr, places, config))
            lpr.train()
        # A restore run's LPR is trained already: no warm-up for its targets.
        warmup = 0 if config.mode == "restore" else config.warmup_epochs
        weight = losses.task_weight(epoch, warmup, config.warmup_weight, config.task_weight)
        started, total_loss = time.time(), 0.0
        bar = tqdm(range(config.steps), desc=f"epoch {epoch} {kind}", disable=not master, mininterval=5)
        for _ in bar:
            lr = cosine_lr(counters[kind], totals[kind], rates[kind], config.min_lr)
            for group in optimisers[kind].param_groups:
                group["lr"] = lr
            with torch.autocast(config.device.split(":")[0], dtype=torch.bfloat16, enabled=chosen == "bf16"):
                if kind == "lpr":
                    loss = lpr_step(wrapped["lpr"], ldr, places, config, rng)
                else:
                    loss = ldr_step(wrapped["ldr"], lpr, splits, config, weight, rng)
            optimisers[kind].zero_grad(set_to_none=True)
            loss.backward()
            optimisers[kind].step()
            counters[kind] += 1
            total_loss += loss.item()
            bar.set_postfix(loss=f"{loss.item():.4f}", lr=f"{lr:.1e}", refresh=False)
        if not master:
            continue
        record = {"epoch": epoch, "trained": kind, "loss": total_loss / config.steps, "lr": lr}
        record["precision"] = chosen
        if val is not None:
            lpr.eval()
            if ldr is not None:
                ldr.eval()
            record.update(evaluate(ldr, lpr, val, config))
        record["seconds"] = time.time() - started
        history.append(record)
        best = max(best, record.get("recall@1", -1.0))
        print(json.dumps(record), flush=True)
        torch.save(
            {
                "ldr": ldr.state_dict() if ldr else None,
                "lpr": lpr.state_dict(),
                "ldr_optimizer": ldr_optimiser.state_dict() if ldr else None,
                "lpr_optimizer": lpr_optimiser.state_dict(),
                "model_args": {"ldr": dataclasses.asdict(ldr_config), "lpr": dataclasses.asdict(lpr_config)},
                "epoch": epoch,
                "steps": counters,
                "best_recall": best,
                "config": dataclasses.asdict(config),
                "history": history,
            },
            out / "ckpt.pt.tmp",
        )
        os.replace(out / "ckpt.pt.tmp", out / "ckpt.pt")  # a killed run leaves the last whole checkpoint
        write_history(out, history)
        plots.training_curves(history, out / "curves.png")
    if ddp:
        dist.destroy_process_group()
    return history


def write_history(out: Path, history: list[dict]) -> None:
    """history.json in full, strict JSON (a value that is not finite, such as the F1max
    threshold of a validation without a true positive, is null); metrics.csv with the scalar
    values (the R@N curve stays in JSON)."""

    def finite(value):
        return None if isinstance(value, float) and not math.isfinite(value) else value

    strict = [{k: finite(v) for k, v in record.items()} for record in history]
    (out / "history.json").write_text(json.dumps(strict, indent=2, allow_nan=False) + "\n")
    keys = list(dict.fromkeys(k for record in history for k, v in record.items() if not isinstance(v, list)))
    with open(out / "metrics.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=keys, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(history)


def main() -> None:
    try:
        run(command_line_config(sys.argv[1:]))
    except (ConfigError, DatasetError) as e:
        sys.exit(f"train: {e}")


if __name__ == "__main__":
    main()
