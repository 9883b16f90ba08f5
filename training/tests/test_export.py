import dataclasses
import hashlib
import json
import shutil

import numpy as np
import onnx
import pytest
import torch

from itdnet_training.export import ELEVATION, INPUT, export, latency, load_export, run, session
from itdnet_training.models import LDR, LPR, PRESETS
from itdnet_training.projection import Projection

PROJECTION = dataclasses.replace(Projection.preset("hdl64"), height=16, width=64)
TRAINING = {"mode": "union", "steps": 6, "batch": 2, "lpr_loss": "ms", "degraded": "a,b,c"}
VALIDATION = {
    "recall@1": 0.5,
    "recall@1%": 0.75,
    "f1max": 0.4,
    "participation_ratio": 7.5,
    "queries_counted": 4,
}


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """The tiny networks (the conftest's seeds) exported once for the tests that read an
    export: each export takes tens of seconds. (ldr, lpr, folder, manifest)."""
    torch.manual_seed(0)
    ldr = LDR(PRESETS["tiny"].ldr)
    torch.manual_seed(0)
    lpr = LPR(PRESETS["tiny"].lpr)
    out = tmp_path_factory.mktemp("export")
    manifest = export(ldr, lpr, out, PROJECTION, 0.31, "tiny", TRAINING, VALIDATION, 0.95)
    return ldr, lpr, out, manifest


def test_export_writes_graphs_that_onnx_runtime_runs_like_torch(exported):
    tiny_ldr, tiny_lpr, folder, manifest = exported

    assert manifest == json.loads((folder / "manifest.json").read_text())
    assert manifest["projection"]["height"] == 16 and manifest["projection"]["sensor"] == "hdl64"
    assert manifest["descriptor_size"] == 16 and manifest["match_threshold"] == 0.31
    assert manifest["grid"] is None
    assert manifest["config"]["lpr"]["height"] == 16
    assert manifest["parity"]["descriptor_through_both"] <= 1e-4
    # The bird's-eye branch takes its rows' elevations; the LDR does not.
    rows = {"name": ELEVATION, "shape": [16], "dtype": "float32"}
    assert manifest["graphs"]["lpr"]["row_elevation"] == rows
    assert "row_elevation" not in manifest["graphs"]["ldr"]
    for name, output, shape in [
        ("ldr", "restored", ["batch", 2, 16, 64]),
        ("lpr", "descriptor", ["batch", 16]),
    ]:
        graph = manifest["graphs"][name]
        path = folder / graph["file"]
        assert graph["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
        assert graph["input"]["name"] == INPUT and graph["output"] == {
            "name": output,
            "shape": shape,
            "dtype": "float32",
        }
        # The FFT mixers are matrix products: no DFT node, which ONNX Runtime runs slowly
        # (and 1.24 refuses in its inverse form).
        ops = {node.op_type for node in onnx.load(path).graph.node}
        assert "DFT" not in ops and "MatMul" in ops

    # A batch size the export never saw: the batch dimension is dynamic.
    images = torch.rand(3, 2, 16, 64)
    with torch.no_grad():
        restored = tiny_ldr(images)
        descriptors = tiny_lpr(restored)
    ort_restored = session(folder / "ldr.onnx").run(None, {INPUT: images.numpy()})[0]
    elevation = PROJECTION.row_elevations()
    ort_descriptors = run(session(folder / "lpr.onnx"), ort_restored, elevation)
    assert np.abs(ort_restored - restored.numpy()).max() <= 1e-4
    assert np.abs(ort_descriptors - descriptors.numpy()).max() <= 1e-4

    timing = latency(folder / "lpr.onnx", images[:1].numpy(), elevation, "cpu", runs=3)
    assert timing["provider"] == "CPUExecutionProvider" and 0 < timing["min_ms"] <= timing["median_ms"]


def test_a_direct_run_exports_its_lpr_alone_and_no_stale_ldr_stays(tmp_path, exported):
    _, tiny_lpr, union, _ = exported
    shutil.copytree(union, tmp_path, dirs_exist_ok=True)
    manifest = export(None, tiny_lpr, tmp_path, PROJECTION, threshold=0.7, preset_name="tiny")
    assert list(manifest["graphs"]) == ["lpr"] and list(manifest["config"]) == ["lpr"]
    assert list(manifest["parity"]) == ["descriptor"] and manifest["parity"]["descriptor"] <= 1e-4
    assert not (tmp_path / "ldr.onnx").exists()


def test_model_card_states_the_graphs_threshold_precision_and_held_out_table(tmp_path, exported):
    from itdnet_training.model_card import card

    manifest = exported[3]
    history = [{"trained": "ldr", "seconds": 60.0, "precision": "fp32"}, {"trained": "lpr", "seconds": 60.0}]
    results = tmp_path / "results.md"
    results.write_text("# Results\n\n## Held-out world (issue 13): R@1 / R@1%\n\n| a | b |\n\n## Next\n")
    text = card(manifest, history, results)
    assert "distance at most 0.3100, calibrated on the validation at 95% precision" in text
    assert "2 epochs (1 LDR, 1 LPR) x 6 steps; 2.0 minutes" in text
    assert "| a | b |" in text and "## Next" not in text
    assert "| 0.500 | 0.750 | 0.400 | 7.5 | 4 |" in text
    assert "Not measured yet" in card(manifest, history, tmp_path / "missing.md")
    # Graphs that started from others' weights name those runs, each under the one it started.
    union = {"mode": "union", "epochs": 12, "steps": 150}
    removal = {"mode": "restore", "epochs": 20, "steps": 150, "ldr_removal": True}
    given = {"training": removal, "epochs": {"ldr": 20, "lpr": 0, "minutes": 50.0, "precision": "fp32"}}
    started = {
        "graphs": {"path": "onnx", "training": union},
        "ldr": {**given, "started_from": {"graphs": {"path": "gone"}}},
    }
    lines = card({**manifest, "started_from": started}, history, results).splitlines()
    at = lines.index(
        "- A run of mode `union`, 2 epochs (1 LDR, 1 LPR) x 6 steps; 2.0 minutes of epochs; precision fp32"
        " (chosen by measurement, `precision.py`)."
    )
    assert lines[at + 1 : at + 4] == [
        "  - Its networks started from those of a run of mode `union`, 12 epochs (6 LDR, 6 LPR) x 150 steps.",
        "  - Its LDR, frozen, is that of a run of mode `restore` (a removal LDR), 20 epochs (20 LDR, 0 LPR)"
        " x 150 steps; 50.0 minutes of epochs; precision fp32 (chosen by measurement, `precision.py`).",
        "    - Its networks started from those of a run of `gone`.",
    ]


def test_an_lpr_with_a_grid_exports_the_descriptor_followed_by_its_grid(tmp_path):
    from itdnet_training.models.bev import BEVConfig

    torch.manual_seed(0)
    tiny = PRESETS["tiny"].lpr
    lpr = LPR(dataclasses.replace(tiny, bev_config=dataclasses.replace(tiny.bev_config, grid=3))).eval()
    manifest = export(None, lpr, tmp_path, PROJECTION, threshold=0.7, preset_name="tiny")
    sectors = 64 // BEVConfig().sector_pool
    assert manifest["grid"] == {"features": 3, "sectors": sectors}
    assert manifest["descriptor_size"] == 16 + 3 * sectors
    assert manifest["graphs"]["lpr"]["output"]["shape"] == ["batch", 16 + 3 * sectors]
    images = torch.rand(3, 2, 16, 64)
    with torch.no_grad():
        descriptors, grids = lpr(images, grid=True)
    row = run(session(tmp_path / "lpr.onnx"), images.numpy(), PROJECTION.row_elevations())
    assert np.abs(row[:, :16] - descriptors.numpy()).max() <= 1e-4
    assert np.abs(row[:, 16:].reshape(3, 3, sectors) - grids.numpy()).max() <= 1e-4


def test_the_graph_reads_another_fields_rows_at_the_elevations_it_is_given(exported):
    _, tiny_lpr, folder, _ = exported
    images = torch.rand(2, 2, 16, 64)
    # An HDL-32E's beams over the same 16 rows: every row points elsewhere.
    other = dataclasses.replace(PROJECTION, fov_up_deg=10.67, fov_down_deg=-30.67).row_elevations()
    with torch.no_grad():
        expected = tiny_lpr(images, elevation=torch.from_numpy(other))
        trained_field = tiny_lpr(images)
    got = run(session(folder / "lpr.onnx"), images.numpy(), other)
    assert np.abs(got - expected.numpy()).max() <= 1e-4
    assert np.abs(got - trained_field.numpy()).max() > 1e-3


def test_an_export_exported_again_from_its_graphs_keeps_its_weights_and_calibration(monkeypatch, tmp_path):
    import sys

    from itdnet_training.export import main

    torch.manual_seed(0)
    # The bird's-eye LPR alone, as shipped: the exporter folds the range branch's linear
    # weights into other constants, so only graphs without it hold every weight by name.
    ldr, lpr = LDR(PRESETS["tiny"].ldr), LPR(dataclasses.replace(PRESETS["tiny"].lpr, range=False))
    with torch.no_grad():  # trained weights, not an initialisation's identical zero biases
        for parameter in [*ldr.parameters(), *lpr.parameters()]:
            parameter.normal_(std=0.1)
    first, second = tmp_path / "first", tmp_path / "second"
    fusion = {"fusion_threshold": 0.42, "fusion_precision": 0.9}  # as calibrate_fusion adds them
    manifest = export(ldr, lpr, first, PROJECTION, 0.31, "tiny", TRAINING, VALIDATION, 0.95) | fusion
    (first / "manifest.json").write_text(json.dumps(manifest))
    assert load_export(first)[2] == manifest

    monkeypatch.setattr(sys, "argv", ["export", f"--graphs_from={first}", f"--out={second}", "--runs=1"])
    main()
    again = json.loads((second / "manifest.json").read_text())
    kept = ("projection", "config", "preset", "match_threshold", "match_precision", "training", "validation")
    assert {k: again[k] for k in [*kept, *fusion]} == {k: manifest[k] for k in [*kept, *fusion]}
    images = np.random.default_rng(0).random((2, 2, 16, 64), dtype=np.float32)
    rows = PROJECTION.row_elevations()
    for name in ("ldr", "lpr"):
        before = run(session(first / f"{name}.onnx"), images, rows)
        assert np.abs(run(session(second / f"{name}.onnx"), images, rows) - before).max() <= 1e-6


def test_an_lpr_is_not_exported_for_a_field_its_birds_eye_branch_was_not_trained_on(tmp_path):
    from itdnet_training.export import ExportError

    lpr = LPR(PRESETS["tiny"].lpr)  # its branch reads the HDL-64E's +3 to -25 deg
    other = dataclasses.replace(PROJECTION, fov_up_deg=15.0, fov_down_deg=-15.0)
    with pytest.raises(ExportError, match="trained on the field 3.0 to -25.0 deg, r_max 80.0 m"):
        export(None, lpr, tmp_path, other, threshold=0.7, preset_name="tiny")
    assert not (tmp_path / "manifest.json").exists()


def test_a_re_export_into_its_own_folder_is_refused(monkeypatch, exported):
    import sys

    from itdnet_training.export import main

    folder = exported[2]
    monkeypatch.setattr(sys, "argv", ["export", f"--graphs_from={folder}", f"--out={folder}/."])
    with pytest.raises(SystemExit, match="--out must be another folder than --graphs_from"):
        main()
    assert (folder / "manifest.json").exists()
