import csv
import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from itdnet_training.data import ImageCache, Split
from itdnet_training.datasets import open_sequence
from itdnet_training.losses import reconstruction_loss
from itdnet_training.models import LDR, LPR, PRESETS, OverlapTransformer
from itdnet_training.projection import Projection
from itdnet_training.train import (
    CHOICES,
    COUNTS,
    RESUMED,
    ConfigError,
    TrainConfig,
    ablated,
    command_line_config,
    cosine_lr,
    epoch_kind,
    load_checkpoint,
    lpr_config_of,
    main,
    parse_overrides,
    projection_of,
    run,
    without_far,
    worlds,
)

TRAINING = Path(__file__).resolve().parents[1]
SHIPPED = TRAINING.parent / "onnx"


def tiny_config(tiny_kitti, out, **changes) -> TrainConfig:
    """The tiny preset on 16 x 64 images of the tiny looped sequence, validated on itself."""
    clean, fog = tiny_kitti
    config = TrainConfig(
        clean=str(clean),
        degraded=str(fog),
        train_sequences="00",
        val_sequence="00",
        rows=16,
        columns=64,
        crop_columns=64,
        exclude_recent=2,
        preset="tiny",
        epochs=2,
        steps=6,
        batch=2,
        lr_ldr=3e-3,
        out=str(out),
    )
    return dataclasses.replace(config, **changes)


def test_overrides_are_checked_against_the_defaults_types():
    config = parse_overrides(
        TrainConfig(), ["--epochs=3", "--lr_lpr=1e-3", "--hard_negatives=False", "--mode=direct"]
    )
    assert (config.epochs, config.lr_lpr, config.hard_negatives, config.mode) == (3, 1e-3, False, "direct")
    for args, message in [
        (["--epoch=3"], "unknown config key 'epoch'"),
        (["--epochs=three"], "--epochs is a int, got 'three'"),
        (["--hard_negatives=yes"], "--hard_negatives is True or False"),
        (["epochs=3"], "overrides are --key=value"),
    ]:
        with pytest.raises(ConfigError, match=message):
            parse_overrides(TrainConfig(), args)


@pytest.mark.parametrize("key", list(CHOICES))
def test_a_value_that_is_not_one_of_an_options_choices_is_refused_before_any_data_is_read(
    tmp_path, monkeypatch, key
):
    # No data at --clean: reading any would fail otherwise.
    monkeypatch.setattr(
        sys, "argv", ["train", f"--clean={tmp_path / 'none'}", f"--out={tmp_path}", f"--{key}=nope"]
    )
    message = f"train: --{key}=nope: not one of {', '.join(CHOICES[key])}"
    with pytest.raises(SystemExit, match=f"^{re.escape(message)}$"):
        main()
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("key", list(COUNTS))
def test_a_count_below_one_is_refused(key):
    with pytest.raises(ConfigError, match=f"^--{key}=0: at least 1$"):
        TrainConfig(**{key: 0})


def test_learning_rate_is_a_cosine_of_the_step_and_modes_alternate_as_algorithm_1():
    assert cosine_lr(0, 100, 1e-4, 1e-6) == pytest.approx(1e-4)
    assert cosine_lr(50, 100, 1e-4, 1e-6) == pytest.approx((1e-4 + 1e-6) / 2)
    assert cosine_lr(100, 100, 1e-4, 1e-6) == pytest.approx(1e-6)
    assert [epoch_kind("union", e) for e in range(4)] == ["ldr", "lpr", "ldr", "lpr"]
    assert [epoch_kind("direct", e) for e in range(2)] == ["lpr", "lpr"]
    with pytest.raises(ConfigError, match="unknown mode"):
        epoch_kind("joint", 0)


def _fresh_models(config: TrainConfig) -> tuple[LDR, LPR]:
    torch.manual_seed(config.seed)  # as run() does before building them
    return LDR(PRESETS["tiny"].ldr), LPR(PRESETS["tiny"].lpr)


def _restoration_error(ldr: LDR, tiny_kitti) -> float:
    clean, fog = tiny_kitti
    projection = dataclasses.replace(Projection.preset("hdl64"), height=16, width=64)
    sequences = open_sequence("kitti", clean, "00"), open_sequence("kitti", fog, "00")
    split = Split(*sequences, ImageCache(projection))
    degraded = torch.from_numpy(np.stack([split.image(i, True) for i in range(len(split))]))
    target = torch.from_numpy(np.stack([split.image(i, False) for i in range(len(split))]))
    with torch.no_grad():
        return reconstruction_loss(ldr.eval()(degraded), target).item()


def test_ablations_switch_off_the_named_components_and_unknown_names_are_errors():
    config = TrainConfig(ablate="fmx,wpn")
    ldr = ablated(config, "ldr", PRESETS["small"].ldr)
    lpr = lpr_config_of(config, Projection.preset("hdl64"))
    assert (ldr.fmx, ldr.sag, lpr.mft, lpr.wpn, lpr.bev) == (False, True, True, False, True)
    assert lpr_config_of(TrainConfig(ablate="bev"), Projection.preset("hdl64")).bev is False
    with pytest.raises(ConfigError, match="--ablate=ddm: not one of fmx, sag, mft"):
        TrainConfig(ablate="fmx,ddm")
    with pytest.raises(ConfigError, match="not OT's"):
        lpr_config_of(TrainConfig(ablate="mft", lpr_model="ot"), Projection.preset("hdl64"))


def test_union_epochs_train_one_module_each_and_resume_continues(tmp_path, tiny_kitti):
    # Epoch 0 trains the LDR with the LPR frozen; resumed, epoch 1 the LPR with the LDR frozen.
    config = tiny_config(tiny_kitti, tmp_path, epochs=1)
    ldr0, lpr0 = _fresh_models(config)
    run(config)
    first = torch.load(tmp_path / "ckpt.pt")
    assert first["epoch"] == 0 and first["history"][0]["trained"] == "ldr"
    assert all(torch.equal(v, lpr0.state_dict()[k]) for k, v in first["lpr"].items())
    assert not all(torch.equal(v, ldr0.state_dict()[k]) for k, v in first["ldr"].items())
    # The training lowered the reconstruction loss of the whole sequence.
    trained = LDR(PRESETS["tiny"].ldr)
    trained.load_state_dict(first["ldr"])
    assert _restoration_error(trained, tiny_kitti) < _restoration_error(ldr0, tiny_kitti)

    with pytest.raises(ConfigError, match="holds a checkpoint: resume it"):
        run(config)  # a new run would overwrite it
    history = run(dataclasses.replace(config, epochs=2, resume=True))
    second = torch.load(tmp_path / "ckpt.pt")
    assert [r["trained"] for r in history] == ["ldr", "lpr"] and second["steps"] == {"ldr": 6, "lpr": 6}
    assert all(torch.equal(v, first["ldr"][k]) for k, v in second["ldr"].items())
    assert not all(torch.equal(v, first["lpr"][k]) for k, v in second["lpr"].items())

    record = json.loads((tmp_path / "history.json").read_text())[1]
    for key in ("recall@1", "recall@5", "recall@1%", "f1max", "ssim", "fss"):
        assert 0.0 <= record[key] <= 1.0, key
    assert record["queries_counted"] == 3 and len(record["recall_curve"]) == 20
    with open(tmp_path / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [row["trained"] for row in rows] == ["ldr", "lpr"] and "recall_curve" not in rows[0]
    assert json.loads((tmp_path / "config.json").read_text())["mode"] == "union"

    # What the exporter loads: the trained pair, at the image size it was trained on.
    ldr, lpr, loaded = load_checkpoint(tmp_path / "ckpt.pt")
    assert all(torch.equal(v, second["lpr"][k]) for k, v in lpr.state_dict().items())
    assert all(torch.equal(v, second["ldr"][k]) for k, v in ldr.state_dict().items())
    assert (projection_of(loaded).height, projection_of(loaded).width) == (16, 64)


@pytest.mark.parametrize(
    "mode, kinds, restores", [("direct", ["lpr"], False), ("separate", ["ldr", "lpr"], True)]
)
def test_direct_and_separate_modes_run(tmp_path, tiny_kitti, mode, kinds, restores):
    history = run(tiny_config(tiny_kitti, tmp_path, mode=mode, epochs=len(kinds), steps=2))
    assert [r["trained"] for r in history] == kinds
    assert ("ssim" in history[-1]) == restores
    assert (torch.load(tmp_path / "ckpt.pt")["ldr"] is not None) == restores


def test_several_worlds_pair_each_clean_tree_with_its_group_of_weathers(tmp_path, tiny_kitti):
    clean, fog = tiny_kitti
    config = tiny_config(tiny_kitti, tmp_path, clean=f"{clean},{fog}", degraded=f"{fog};{fog},{clean}")
    assert worlds(config) == [(str(clean), [str(fog)]), (str(fog), [str(fog), str(clean)])]
    alone = [(str(clean), [str(clean)]), (str(fog), [str(fog)])]
    assert worlds(dataclasses.replace(config, degraded="")) == alone
    with pytest.raises(ConfigError, match="2 clean trees"):
        worlds(dataclasses.replace(config, degraded=f"{fog},{clean}"))
    history = run(dataclasses.replace(config, mode="direct", epochs=1, steps=2, far_loss=1.0))
    assert history[-1]["trained"] == "lpr"


def test_the_bird_eye_rings_span_and_spectrum_are_options_of_a_run():
    projection = Projection.preset("hdl64")
    base = TrainConfig(preset="bev")
    config = dataclasses.replace(base, bev_span="16:80", bev_rings=16, bev_frequencies=8)
    bev = lpr_config_of(config, projection).bev_config
    assert (bev.near_m, bev.far_m, bev.rings, bev.frequencies) == (16.0, 80.0, 16, 8)
    preset = lpr_config_of(base, projection).bev_config  # the shipped recipe's: 15 rings to 60 m
    assert (preset.near_m, preset.far_m, preset.rings, preset.frequencies) == (0.0, 60.0, 15, 16)
    with pytest.raises(ConfigError, match="NEAR:FAR"):
        lpr_config_of(dataclasses.replace(base, bev_span="16-60"), projection)


def test_far_loss_empties_the_returns_beyond_the_cut_and_keeps_the_rest():
    image = np.full((2, 2, 3), 0.5, dtype=np.float32)  # 40 m at r_max 80
    image[0, 0] = [0.25, 0.75, -1.0]  # 20 m, 60 m, empty
    cut = without_far(image, 50.0, 80.0)
    assert cut[:, 0, 1].tolist() == [-1.0, -1.0]  # 60 m is gone, both channels
    assert cut[0, 0, 0] == 0.25 and cut[0, 0, 2] == -1.0 and (cut[:, 1] == 0.5).all()
    assert image[0, 0, 1] == 0.75  # the cached image is left as it was


def test_separate_with_a_given_ldr_trains_only_the_lpr_and_keeps_that_ldr(tmp_path, tiny_kitti):
    # The paper's "OT + ITDNet-D": the LDR of a separate run, paired with a new LPR.
    apart = run(tiny_config(tiny_kitti, tmp_path / "apart", mode="separate", epochs=1, steps=2))
    assert [r["trained"] for r in apart] == ["ldr"]
    given = tmp_path / "apart" / "ckpt.pt"
    config = tiny_config(tiny_kitti, tmp_path / "paired", mode="separate", ldr_from=str(given), steps=2)
    history = run(config)
    assert [r["trained"] for r in history] == ["lpr", "lpr"] and "ssim" in history[-1]
    saved = torch.load(tmp_path / "paired" / "ckpt.pt")
    ldr = torch.load(given)["ldr"]
    assert all(torch.equal(v, ldr[k]) for k, v in saved["ldr"].items())
    assert saved["steps"] == {"ldr": 0, "lpr": 4}
    with pytest.raises(ConfigError, match="separate or union mode, not in direct"):
        run(dataclasses.replace(config, mode="direct", out=str(tmp_path / "direct_given")))
    run(tiny_config(tiny_kitti, tmp_path / "direct", mode="direct", epochs=1, steps=1))
    with pytest.raises(ConfigError, match="has no LDR"):
        run(
            dataclasses.replace(
                config, ldr_from=str(tmp_path / "direct" / "ckpt.pt"), out=str(tmp_path / "none")
            )
        )


def test_training_runs_under_torchrun_with_two_processes(tmp_path, tiny_kitti):
    config = tiny_config(tiny_kitti, tmp_path, steps=2)
    overrides = [f"--{f.name}={getattr(config, f.name)}" for f in dataclasses.fields(config)]
    command = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2"]
    environment = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(TRAINING)}
    result = subprocess.run(
        [*command, "-m", "itdnet_training.train", *overrides],
        env=environment,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-3000:]
    history = json.loads((tmp_path / "history.json").read_text())
    assert [r["trained"] for r in history] == ["ldr", "lpr"]
    # Only rank 0 logs: one record line per epoch.
    assert sum(line.startswith('{"epoch"') for line in result.stdout.splitlines()) == 2


def test_overlaptransformer_baseline_trains_and_reloads_from_its_checkpoint(tmp_path, tiny_kitti):
    # OverlapTransformer's stem collapses 64 rows: full-height images of 64 columns.
    config = tiny_config(tiny_kitti, tmp_path, mode="direct", lpr_model="ot", rows=64, epochs=1, steps=2)
    history = run(config)
    assert [r["trained"] for r in history] == ["lpr"] and "recall@1" in history[0]
    ldr, lpr, loaded = load_checkpoint(tmp_path / "ckpt.pt")
    assert ldr is None and isinstance(lpr, OverlapTransformer) and loaded.lpr_model == "ot"
    saved = torch.load(tmp_path / "ckpt.pt")["lpr"]
    assert all(torch.equal(v, saved[k]) for k, v in lpr.state_dict().items())


def test_a_resume_is_the_checkpoints_config_with_the_command_lines_overrides(tmp_path):
    with pytest.raises(ConfigError, match=f"^--resume=True: no checkpoint at {re.escape(str(tmp_path))}"):
        command_line_config([f"--out={tmp_path}", "--resume=True"])
    # A checkpoint of its config alone, from an older version (without bev_phase, with an
    # option since retired): what the command line reads of it.
    saved = TrainConfig(
        mode="direct", lpr_model="ot", preset="tiny", ablate="fmx", rows=64, out=str(tmp_path),
        clean="twin/clean", degraded="twin/snow", epochs=40, lr_lpr=1e-3,
    )  # fmt: skip
    older = {k: v for k, v in dataclasses.asdict(saved).items() if k != "bev_phase"} | {"retired": 1}
    torch.save({"config": older}, tmp_path / "ckpt.pt")
    config = command_line_config([f"--out={tmp_path}", "--resume=True", "--epochs=50", "--mode=direct"])
    assert config == dataclasses.replace(saved, epochs=50, resume=True)
    assert command_line_config([f"--out={tmp_path}"]).mode == "union"  # not resuming: the defaults


def test_a_resume_that_contradicts_the_checkpoint_is_refused_and_one_without_those_flags_continues(
    tmp_path, monkeypatch, tiny_kitti
):
    config = tiny_config(tiny_kitti, tmp_path, mode="direct", epochs=1, steps=1)
    run(config)
    # The command line of the tiny run, without what the checkpoint fixes, two epochs now.
    common = [
        f"--{f.name}={getattr(config, f.name)}" for f in dataclasses.fields(config) if f.name not in RESUMED
    ]
    resume = [*common, "--epochs=2", "--resume=True"]
    refused = [("mode", "union", "direct"), ("lpr_model", "ot", "itdnet"), ("rows", 64, 16)]
    refused += [("bev_phase", True, False)]
    for key, value, saved in refused:
        monkeypatch.setattr(sys, "argv", ["train", *resume, f"--{key}={value}"])
        checkpoint = tmp_path / "ckpt.pt"
        message = f"train: --{key}={value}: the checkpoint {checkpoint} was trained with {key}={saved}"
        with pytest.raises(SystemExit, match=f"^{re.escape(message)} \\(resume it without --{key}\\)$"):
            main()
    monkeypatch.setattr(sys, "argv", ["train", *resume])
    main()
    history = json.loads((tmp_path / "history.json").read_text())
    assert [r["trained"] for r in history] == ["lpr", "lpr"] and "ssim" not in history[-1]
    resumed = torch.load(tmp_path / "ckpt.pt")
    assert resumed["ldr"] is None and resumed["config"]["preset"] == "tiny" and resumed["steps"]["lpr"] == 2

    def killed_while_saving(state, path):
        Path(path).write_bytes(b"half a checkpoint")
        raise OSError("no space left on device")

    monkeypatch.setattr(torch, "save", killed_while_saving)
    monkeypatch.setattr(sys, "argv", ["train", f"--out={tmp_path}", "--resume=True", "--epochs=3"])
    with pytest.raises(OSError, match="no space left"):
        main()
    assert torch.load(tmp_path / "ckpt.pt")["epoch"] == 1  # the last whole checkpoint is kept


def test_the_shipped_graphs_load_back_into_networks_that_compute_what_they_compute():
    from itdnet_training.export import INPUT, run, session
    from itdnet_training.models import LDRConfig, LPRConfig
    from itdnet_training.train import load_graphs, load_weights

    configs, weights = load_graphs(SHIPPED)
    ldr, lpr = LDR(LDRConfig(**configs["ldr"])).eval(), LPR(LPRConfig(**configs["lpr"])).eval()
    load_weights(ldr, weights["ldr"], "onnx")
    load_weights(lpr, weights["lpr"], "onnx")
    image = torch.rand(1, 2, 64, 256, generator=torch.Generator().manual_seed(0)) * 2 - 1
    with torch.no_grad():
        restored = ldr(image)
        descriptor, grid = lpr(image, grid=True)
    served = run(session(SHIPPED / "lpr.onnx"), image.numpy(), Projection.preset("hdl64").row_elevations())
    assert (
        np.abs(session(SHIPPED / "ldr.onnx").run(None, {INPUT: image.numpy()})[0] - restored.numpy()).max()
        < 1e-4
    )
    assert np.abs(served - torch.cat([descriptor, grid.flatten(1)], 1).numpy()).max() < 1e-4
    with pytest.raises(ConfigError, match="no weights for head.weight"):
        load_weights(ldr, {k: v for k, v in weights["ldr"].items() if k != "head.weight"}, "onnx")


def test_restore_trains_a_removal_ldr_for_the_shipped_lpr_and_leaves_that_lpr_as_it_was(tmp_path, tiny_kitti):
    from itdnet_training.export import started_from
    from itdnet_training.train import load_graphs

    config = tiny_config(
        tiny_kitti, tmp_path, mode="restore", rows=64, columns=256, crop_columns=256, epochs=1, steps=1
    )
    config = dataclasses.replace(config, preset="bev", ldr_removal=True)
    with pytest.raises(ConfigError, match="give --graphs_from"):
        run(config)
    history = run(dataclasses.replace(config, graphs_from=str(SHIPPED)))
    assert [r["trained"] for r in history] == ["ldr"]
    assert {"to_clean_restored", "to_clean_as_sent", "removed_weather", "removed_scene"} <= set(history[0])
    saved = torch.load(tmp_path / "ckpt.pt")
    assert saved["model_args"]["ldr"]["removal"] is True
    _, weights = load_graphs(SHIPPED)
    assert all(torch.equal(v, weights["lpr"][k]) for k, v in saved["lpr"].items())
    # A separate run trains a new LPR behind that removal LDR, and a union run the shipped
    # one on the queries it restores; the LDR is kept as it was trained.
    for mode, start in (("separate", ""), ("union", str(SHIPPED))):
        out = tmp_path / f"behind_{mode}"
        behind = dataclasses.replace(config, mode=mode, ldr_removal=False, graphs_from=start, out=str(out))
        history = run(dataclasses.replace(behind, ldr_from=str(tmp_path / "ckpt.pt")))
        assert [r["trained"] for r in history] == ["lpr"] and "removed_weather" in history[0]
        trained = torch.load(out / "ckpt.pt")
        assert all(torch.equal(v, saved["ldr"][k]) for k, v in trained["ldr"].items())
        assert trained["steps"] == {"ldr": 0, "lpr": 1}
    # Its export names where its weights came from: the shipped graphs, and the restore run
    # whose LDR it was given, which itself started from them.
    start = started_from(trained["config"])
    assert start["graphs"]["training"] == json.loads((SHIPPED / "manifest.json").read_text())["training"]
    assert start["ldr"]["training"]["mode"] == "restore" and start["ldr"]["epochs"]["ldr"] == 1
    assert start["ldr"]["started_from"]["graphs"]["path"] == str(SHIPPED)
    # A given LDR of the shipped one's architecture (a restore run without removal) is kept
    # too, not replaced by the graphs' LDR.
    restoring = dataclasses.replace(
        config, ldr_removal=False, graphs_from=str(SHIPPED), out=str(tmp_path / "r")
    )
    run(restoring)
    given = torch.load(tmp_path / "r" / "ckpt.pt")["ldr"]
    behind = dataclasses.replace(restoring, mode="union", ldr_from=str(tmp_path / "r" / "ckpt.pt"))
    run(dataclasses.replace(behind, out=str(tmp_path / "behind_restoring")))
    kept = torch.load(tmp_path / "behind_restoring" / "ckpt.pt")["ldr"]
    assert all(torch.equal(v, given[k]) for k, v in kept.items())
    assert not all(torch.equal(v, weights["ldr"][k]) for k, v in given.items())


def test_fine_tuning_the_shipped_graphs_on_another_sensor_gives_the_birds_eye_that_sensors_field(
    tmp_path, tiny_kitti
):
    from itdnet_training.train import load_graphs

    config = tiny_config(
        tiny_kitti, tmp_path, mode="direct", rows=64, columns=256, crop_columns=256, epochs=1, steps=1
    )
    config = dataclasses.replace(config, preset="bev", sensor="os1-64", graphs_from=str(SHIPPED))
    run(config)
    shipped = load_graphs(SHIPPED)[0]["lpr"]["bev_config"]
    tuned = json.loads(json.dumps(torch.load(tmp_path / "ckpt.pt")["model_args"]["lpr"]["bev_config"]))
    os1 = Projection.preset("os1-64")
    geometry = {"fov_up_deg": os1.fov_up_deg, "fov_down_deg": os1.fov_down_deg, "r_max": os1.r_max}
    assert {k: tuned[k] for k in geometry} == geometry != {k: shipped[k] for k in geometry}
    # Everything else of the branch (rings, sectors, grid, ...) is the shipped graphs'.
    assert {k: v for k, v in tuned.items() if k not in geometry} == {
        k: v for k, v in shipped.items() if k not in geometry
    }


def test_weather_returns_are_those_the_clean_scene_does_not_hold_within_a_metre():
    from itdnet_training.train import weather_returns

    # Ranges / 80 m: a return 0.5 m off, one 4 m off, one where the clean scan has none, an empty pixel.
    degraded = torch.tensor([[10.5, 14.0, 6.0, -80.0]]) / 80.0
    clean = torch.tensor([[10.0, 10.0, -80.0, 12.0]]) / 80.0
    as_images = [torch.stack([x, x]).reshape(1, 2, 1, 4) for x in (degraded, clean)]
    assert weather_returns(*as_images, r_max=80.0).flatten().tolist() == [False, True, True, False]
