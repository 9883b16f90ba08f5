import dataclasses
import math

import pytest
import torch
from torch import nn

from itdnet_training.models import LDR, LDRConfig, LPRConfig, OTConfig, OverlapTransformer
from itdnet_training.models.dft import RealDFT2, bins
from itdnet_training.models.ldr import DDM
from itdnet_training.models.profile import table
from itdnet_training.models.wavelet import dwt, idwt
from itdnet_training.projection import Projection


@pytest.mark.parametrize("height, width, band", [(16, 64, 1.0), (7, 33, 1.0), (8, 30, 1.0), (16, 64, 0.25)])
def test_matmul_dft_equals_torch_fft(height, width, band):
    torch.manual_seed(0)
    x = torch.randn(2, 3, height, width, dtype=torch.float64)
    dft = RealDFT2(band)
    kept = bins(width, band)
    spectrum = dft.forward(x.float())
    expected = torch.fft.rfft2(x, norm="ortho")[..., :kept].transpose(-1, -2)  # (..., K, H)
    assert spectrum.shape == (2, 3, kept, 2 * height)
    assert torch.allclose(spectrum[..., :height].double(), expected.real, atol=1e-5)
    assert torch.allclose(spectrum[..., height:].double(), expected.imag, atol=1e-5)
    # The inverse of any spectrum, Hermitian or not, is irfft2 of it padded with zeros.
    spec = torch.randn(2, 3, height, kept, dtype=torch.complex128)
    padded = torch.zeros(2, 3, height, width // 2 + 1, dtype=torch.complex128)
    padded[..., :kept] = spec
    expected = torch.fft.irfft2(padded, s=(height, width), norm="ortho")
    packed = torch.cat([spec.real, spec.imag], dim=-2).transpose(-1, -2).float()
    assert torch.allclose(dft.inverse(packed, width).double(), expected, atol=1e-5)


def test_frequency_band_is_a_share_of_the_spectrum():
    assert bins(1024, 1.0) == 513
    assert bins(1024, 1 / 32) == bins(512, 1 / 16) == 17
    with pytest.raises(ValueError, match="share"):
        RealDFT2(0.0)


def test_haar_dwt_is_inverted_by_idwt_and_splits_by_direction():
    x = torch.randn(2, 3, 8, 16)
    assert torch.allclose(idwt(dwt(x)), x, atol=1e-6)
    # Rows alternating +1/-1: all energy in LH (high-pass down the rows).
    rows = torch.tensor([1.0, -1.0]).repeat(4)[:, None].expand(8, 16)[None, None]
    bands = dwt(rows)[0, 0]
    assert torch.allclose(bands[1], torch.full((4, 8), 2.0))
    assert bands[[0, 2, 3]].abs().max() == 0


def test_ldr_keeps_the_image_shape_at_crop_and_scan_sizes(tiny_ldr):
    # The same weights restore training crops and full scans (the DFT follows the size).
    for shape in [(3, 2, 16, 64), (1, 2, 32, 120)]:
        assert tiny_ldr(torch.rand(shape)).shape == shape


def test_fresh_ddm_is_the_identity_once_its_fmx_gates_close():
    # Each residual adds the running value once, and every branch starts silent (SMX and
    # FFN end in zeros, the FMX gates nearly closed): closing the gates fully leaves the
    # identity. Adding an input twice, as eqs. 8-10 read literally, would give 4x here.
    ddm = DDM(channels=4, kernel=3, band=1.0, expansion=2)
    for fmx in (ddm.fmx1, ddm.fmx2):
        nn.init.constant_(fmx.gate.bias, -1e4)
    x = torch.randn(2, 4, 8, 16)
    assert torch.allclose(ddm(x), x, atol=1e-6)


def test_fresh_deep_ldr_does_not_amplify_its_input():
    # The paper preset's depth (3/4/5/6 blocks); with branches at full strength from the
    # start this output was 2e5 away from its input.
    torch.manual_seed(0)
    ldr = LDR(LDRConfig(channels=4, blocks=(3, 4, 5, 6), sag_sizes=((2, 4),)))
    x = torch.rand(2, 2, 16, 64)
    with torch.no_grad():
        assert (ldr(x) - x).abs().max() < 2


def test_lpr_descriptor_is_a_unit_vector_of_the_configured_size(tiny_lpr):
    descriptors = tiny_lpr(torch.rand(3, 2, 16, 64))
    assert descriptors.shape == (3, 16)
    assert torch.allclose(descriptors.norm(dim=1), torch.ones(3), atol=1e-5)
    with pytest.raises(ValueError, match="16-row images"):
        tiny_lpr(torch.rand(1, 2, 32, 64))


@pytest.mark.parametrize("make", ["lpr", "ot"])
def test_descriptor_does_not_depend_on_batch_mates(make, tiny_lpr):
    model = tiny_lpr if make == "lpr" else _tiny_ot()
    model.eval()
    batch = torch.rand(4, 2, 16, 64)
    with torch.no_grad():
        alone = model(batch[:1])
        together = model(batch)
        batch[1:] = torch.rand(3, 2, 16, 64)
        others = model(batch)
    assert torch.allclose(together[:1], alone, atol=1e-6)
    assert torch.allclose(others[:1], alone, atol=1e-6)


def _tiny_ot() -> OverlapTransformer:
    torch.manual_seed(0)
    config = OTConfig(
        height=16,
        stem_channels=(4, 8, 8, 8, 8),
        stem_strides=(2, 2, 2, 2, 1),
        dim=16,
        heads=2,
        ffn_expansion=2,
        vlad_channels=16,
        clusters=4,
        descriptor_size=8,
    )
    return OverlapTransformer(config)


def test_lpr_descriptor_is_unchanged_by_rolls_of_its_column_period(tiny_lpr):
    # column_stride 1, three scales (each halving), widest window 8: a period of 64 columns.
    tiny_lpr.eval()
    image = torch.rand(1, 2, 16, 128)
    with torch.no_grad():
        d = tiny_lpr(image)
        assert torch.allclose(tiny_lpr(image.roll(64, dims=3)), d, atol=1e-5)
        assert not torch.allclose(tiny_lpr(image.roll(1, dims=3)), d, atol=1e-5)


def test_overlap_transformer_is_invariant_to_any_column_roll():
    ot = _tiny_ot().eval()
    image = torch.rand(2, 2, 16, 64)
    with torch.no_grad():
        d = ot(image)
        assert d.shape == (2, 8)
        for shift in (1, 5, 63):
            assert torch.allclose(ot(image.roll(shift, dims=3)), d, atol=1e-5)


def test_configs_refuse_shapes_they_cannot_run():
    with pytest.raises(ValueError, match="one entry per level"):
        LDRConfig(blocks=(1, 1, 1))
    with pytest.raises(ValueError, match="too few"):
        LPRConfig(height=16, stem_channels=(8, 8))
    with pytest.raises(ValueError, match="not 1"):
        OTConfig(height=128)
    with pytest.raises(ValueError, match="needs the range branch, the bird's-eye branch or both"):
        LPRConfig(range=False, bev=False)


def test_profile_counts_every_preset_and_the_paper_preset_is_paper_sized():
    rows = table(Projection.preset("hdl64"))
    assert [(name, net) for name, net, _, _ in rows] == [
        ("small", "LDR"),
        ("small", "LPR"),
        ("bev", "LDR"),
        ("bev", "LPR"),
        ("paper", "LDR"),
        ("paper", "LPR"),
        ("tiny", "LDR"),
        ("tiny", "LPR"),
        ("baseline", "OverlapTransformer"),
    ]
    params = {(name, net): p for name, net, p, _ in rows}
    # The paper reports 29.86 M parameters in all; OverlapTransformer ~18.5 M.
    assert 28e6 < params["paper", "LDR"] + params["paper", "LPR"] < 32e6
    assert 17e6 < params["baseline", "OverlapTransformer"] < 20e6
    assert all(flops > 0 for *_, flops in rows)


@pytest.mark.parametrize(
    "network, switch, gone",
    [
        ("ldr", "fmx", "fmx1"),
        ("ldr", "sag", "sag."),
        ("lpr", "mft", "mft.0.attention"),
        ("lpr", "wpn", "vlads.1"),
        ("lpr", "bev", "bev.convs"),
        ("lpr", "range", "transformer."),
    ],
)
def test_each_ablation_removes_its_component_and_the_network_still_runs(network, switch, gone):
    from itdnet_training.models import LPR, PRESETS

    full = getattr(PRESETS["tiny"], network)
    build = LDR if network == "ldr" else LPR
    whole, ablated = build(full), build(dataclasses.replace(full, **{switch: False}))
    assert any(gone in name for name, _ in whole.named_parameters())
    assert not any(gone in name for name, _ in ablated.named_parameters())
    image = torch.randn(2, 2, 16, 64)
    assert ablated(image).shape == whole(image).shape


def test_polar_grid_holds_each_rings_highest_point_above_the_ground():
    from itdnet_training.models.bev import BEVConfig, PolarGrid

    config = BEVConfig(rings=20)  # 4 m rings over 80 m, sensor 2 m above the ground
    grid = PolarGrid(config, height=64)
    image = torch.full((1, 2, 64, 8), -1.0)
    # Row 40's elevation is 3 - 40.5 * 28 / 64 = -14.72 deg: 10 m of range lies 9.67 m
    # along the ground (ring 2) and 2.54 m below the sensor, clamped to the ground (0).
    image[0, 0, 40, 3] = 10.0 / 80.0
    # Row 2 (+2.12 deg): 30 m lies in ring 7, 1.11 m above the sensor: 3.11 m above ground.
    image[0, 0, 2, 5] = 30.0 / 80.0
    heights, occupied = grid(image)[0]
    assert occupied.sum() == 2 and occupied[2, 3] == 1 and occupied[7, 5] == 1
    assert heights[2, 3] == 0.0
    assert heights[7, 5].item() == pytest.approx(
        2.0 + 30.0 * math.sin(math.radians(3 - 2.5 * 28 / 64)), abs=1e-5
    )


def test_polar_grid_reads_another_sensors_rows_at_the_elevations_it_is_given():
    from itdnet_training.models.bev import BEVConfig, PolarGrid
    from itdnet_training.projection import Projection

    grid = PolarGrid(BEVConfig(rings=20), height=64)  # built for the HDL-64E's +3 to -25 deg
    image = torch.full((1, 2, 64, 8), -1.0)
    image[0, 0, 2, 5] = 30.0 / 80.0
    # The same pixel of an HDL-32E's 64 rows (+10.67 to -30.67 deg) points 8.5 deg higher.
    hdl32 = dataclasses.replace(Projection.preset("hdl32"), height=64)
    elevation = hdl32.row_elevations()
    heights, occupied = grid(image, torch.from_numpy(elevation))[0]
    ring = int(30.0 * math.cos(elevation[2]) // 4)
    assert occupied.sum() == 1 and occupied[ring, 5] == 1
    assert heights[ring, 5].item() == pytest.approx(2.0 + 30.0 * math.sin(elevation[2]), abs=1e-5)
    assert elevation[2] == pytest.approx(math.radians(10.67 - 2.5 * 41.34 / 64), abs=1e-6)


@pytest.mark.parametrize("phase", [False, True])
def test_birds_eye_features_do_not_change_when_the_sensor_turns(phase):
    from itdnet_training.models.bev import BEVBranch, BEVConfig

    torch.manual_seed(0)
    branch = BEVBranch(BEVConfig(phase=phase), height=64)
    image = torch.rand(2, 2, 64, 256)
    features, grid = branch(image)
    assert features.shape == (2, branch.features) and grid is None
    for shift in (4, 36, 128):  # whole sectors of 4 columns
        assert torch.allclose(branch(torch.roll(image, shift, dims=-1))[0], features, atol=1e-5)
    assert not torch.allclose(branch(torch.flip(image, dims=[-2]))[0], features, atol=1e-3)


def test_birds_eye_grid_of_a_turned_scan_is_itself_rolled_and_shift_similarity_finds_it():
    from itdnet_training.models.bev import BEVBranch, BEVConfig, shift_similarity

    torch.manual_seed(0)
    branch = BEVBranch(BEVConfig(grid=8), height=64)
    image = torch.rand(2, 2, 64, 256)
    _, grid = branch(image)
    assert grid.shape == (2, 8, 64)  # 256 columns in sectors of 4
    assert torch.allclose(grid.flatten(1).norm(dim=1), torch.ones(2), atol=1e-5)
    _, turned = branch(torch.roll(image, 36, dims=-1))
    assert torch.allclose(turned, torch.roll(grid, 9, dims=-1), atol=1e-5)
    similarity = shift_similarity(grid, turned)
    assert torch.allclose(similarity.diagonal(), torch.ones(2), atol=1e-4)
    assert (similarity[0, 1] < 1 - 1e-3) and (similarity[1, 0] < 1 - 1e-3)


def test_shift_similarity_is_the_best_inner_product_over_circular_shifts():
    from itdnet_training.models.bev import shift_similarity

    torch.manual_seed(1)
    a, b = torch.randn(3, 4, 10), torch.randn(2, 4, 10)
    brute = torch.stack([torch.einsum("nds,mds->nm", a, torch.roll(b, k, dims=-1)) for k in range(10)]).amax(
        dim=0
    )
    assert torch.allclose(shift_similarity(a, b), brute, atol=1e-4)


def test_cross_spectrum_tells_apart_rings_turned_against_each_other():
    from itdnet_training.models.bev import azimuth_spectrum, cross_spectrum

    # Two rings with one bump each; turning one ring alone keeps every ring's magnitudes
    # but changes how the rings line up, which only the cross-spectrum sees.
    rings = torch.zeros(1, 1, 2, 32)
    rings[0, 0, 0, 3], rings[0, 0, 1, 10] = 1.0, 1.0
    turned = rings.clone()
    turned[0, 0, 1] = torch.roll(rings[0, 0, 1], 7)
    assert torch.allclose(azimuth_spectrum(turned, 8), azimuth_spectrum(rings, 8), atol=1e-5)
    assert not torch.allclose(cross_spectrum(turned, 8), cross_spectrum(rings, 8), atol=1e-3)
    whole = torch.roll(rings, 11, dims=-1)
    assert torch.allclose(cross_spectrum(whole, 8), cross_spectrum(rings, 8), atol=1e-5)


def test_a_removal_ldr_drops_the_returns_it_takes_for_weather_and_keeps_the_rest_as_measured():
    from itdnet_training.models import PRESETS

    torch.manual_seed(0)
    ldr = LDR(dataclasses.replace(PRESETS["tiny"].ldr, removal=True)).eval()
    image = torch.rand(2, 2, 16, 64)
    image[:, :, :, :8] = -1.0  # empty pixels
    last = ldr.head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(-1.0)  # nothing is weather: the scan as it came, bit for bit
        assert torch.equal(ldr(image), image)
        last.weight[0, 0] = 1e3  # weather where the first feature is positive
        logits = ldr(image, logits=True)
        restored = ldr(image)
    weather = (logits > 0).expand_as(image)
    assert 0 < weather.float().mean() < 1
    assert (restored[weather] == -1.0).all() and torch.equal(restored[~weather], image[~weather])
    with pytest.raises(ValueError, match="only a removal LDR"):
        LDR(PRESETS["tiny"].ldr)(image, logits=True)
