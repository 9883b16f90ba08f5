import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from itdnet_training.points import read
from itdnet_training.projection import ATAN_COEFFS, EMPTY, Projection, ProjectionError, atan2

FIXTURES = Path(__file__).resolve().parents[2] / "tests" / "fixtures" / "projection"
HDL64 = Projection.preset("hdl64")


def scan_of(fixture_name: str) -> tuple[str, str]:
    seq, frame, _ = fixture_name.split("_")
    return seq, frame


@pytest.mark.parametrize("fixture", sorted(p.name for p in FIXTURES.glob("*_hdl64.npy")))
def test_real_scan_projects_bit_for_bit_like_the_rust_golden_fixture(kitti, fixture):
    seq, frame = scan_of(fixture)
    image = HDL64.project(read(kitti / "sequences" / seq / "velodyne" / f"{frame}.bin"))
    golden = np.load(FIXTURES / fixture)
    assert image.shape == golden.shape == (2, 64, 1024) and image.dtype == golden.dtype == np.float32
    differ = np.argwhere(image.view(np.uint32) != golden.view(np.uint32))
    assert len(differ) == 0, f"{len(differ)} values differ, first (channel, row, col): {differ[:5].tolist()}"


def test_every_real_scan_has_a_golden_fixture(kitti):
    scans = {f"{p.parents[1].name}_{p.stem}" for p in kitti.glob("sequences/*/velodyne/*.bin")}
    fixtures = {p.name.removesuffix("_hdl64.npy") for p in FIXTURES.glob("*_hdl64.npy")}
    assert scans and scans == fixtures


def rust_atan2(y: float, x: float) -> float:
    """A line-by-line transliteration of the scalar Rust `atan2` (Python floats are doubles)."""
    ax, ay = abs(x), abs(y)
    num, den = (ax, ay) if ay > ax else (ay, ax)
    if den == 0.0:
        return 0.0
    t = num / den
    s = t * t
    p = ATAN_COEFFS[9]
    for c in reversed(ATAN_COEFFS[:9]):
        p = p * s + c
    a = p * t
    if ay > ax:
        a = math.pi / 2 - a
    if x < 0.0:
        a = math.pi - a
    return -a if y < 0.0 else a


def test_vectorised_atan2_is_bit_identical_to_the_scalar_rust_algorithm():
    rng = np.random.default_rng(0)
    y, x = rng.normal(size=(2, 3000)) * np.repeat([1e-3, 1.0, 80.0], 1000)
    y, x = np.append(y, [0.0, 0.0, -0.0, 1.0, -1.0]), np.append(x, [0.0, -1.0, 2.0, 1.0, -1.0])
    expected = np.array([rust_atan2(a, b) for a, b in zip(y, x, strict=True)])
    assert np.array_equal(atan2(y, x).view(np.int64), expected.view(np.int64))


def test_polynomial_atan2_is_within_3e9_of_numpy_and_exact_at_the_axes():
    angle = np.arange(2000) * 0.00314159 - 3.14
    for r in (1e-3, 1.0, 80.0):
        y, x = r * np.sin(angle), r * np.cos(angle)
        assert np.abs(atan2(y, x) - np.arctan2(y, x)).max() < 3e-9
    assert atan2(np.array([0.0]), np.array([-1.0]))[0] == math.pi
    assert atan2(np.array([0.0]), np.array([0.0]))[0] == 0.0


def cloud(*points: tuple[float, float, float, float]) -> np.ndarray:
    return np.array(points, dtype=np.float32)


def test_forward_point_lands_in_the_middle_column():
    index, row, col, r = HDL64.pixels(cloud((10.0, 0.0, 0.0, 0.5)))
    assert col.tolist() == [HDL64.width // 2]
    # 0 deg is 3/28 of the way down a +3..-25 deg field.
    assert row.tolist() == [math.floor(3.0 / 28.0 * 64.0)]
    assert r.tolist() == [10.0] and index.tolist() == [0]


def test_left_point_is_left_of_centre_and_behind_wraps_to_the_edges():
    _, _, col, _ = HDL64.pixels(cloud((0, 10, 0, 0), (-10, 0, 0, 0), (-10, -1e-4, 0, 0)))
    assert col.tolist() == [HDL64.width // 4, 0, HDL64.width - 1]


def test_points_outside_range_limits_are_dropped_and_outside_fov_clamped():
    index, row, _, _ = HDL64.pixels(cloud((1, 0, 0, 0), (81, 0, 0, 0), (10, 0, 5, 0), (10, 0, -9, 0)))
    assert index.tolist() == [2, 3]
    assert row.tolist() == [0, 63]


def test_nearest_point_wins_and_first_wins_a_tie():
    points = cloud((20, 0, 0, 0.1), (10, 0, 0, 0.2), (10, 0, 0, 0.3))
    image = HDL64.project(points)
    _, (row,), (col,), _ = HDL64.pixels(points[:1])
    assert image[0, row, col] == np.float32(10.0 / 80.0)
    assert image[1, row, col] == np.float32(0.2)
    assert np.count_nonzero(image != EMPTY) == 2


def test_intensity_is_scaled_and_clamped_and_empty_pixels_are_minus_one():
    os1 = Projection.preset("os1-64")
    image = os1.project(cloud((10, 0, 0, 51.0), (0, 10, 0, 300.0), (0, -10, 0, -5.0)))
    assert sorted(image[1][image[1] != EMPTY].tolist()) == [0.0, np.float32(51.0 / 255.0), 1.0]
    assert np.count_nonzero(image[0] == EMPTY) == 64 * 1024 - 3


def test_unproject_then_project_returns_the_same_pixels(kitti):
    image = HDL64.project(read(kitti / "sequences" / "00" / "velodyne" / "000000.bin"))
    again = HDL64.project(HDL64.unproject(image))
    assert np.array_equal(again == EMPTY, image == EMPTY)
    assert np.array_equal(again[1], image[1])
    assert np.abs(again[0] - image[0]).max() < 1e-6


def test_unproject_returns_points_near_the_originals():
    points = cloud((10, 5, -1, 0.5), (-30, 2, 0.5, 1.0))
    back = HDL64.unproject(HDL64.project(points))
    assert back.shape == (2, 4) and back.dtype == np.float32
    for p in points:
        nearest = np.linalg.norm(back[:, :3] - p[:3], axis=1).min()
        # Half a pixel diagonal at this range: 0.44 deg x 0.18 deg at <= 30 m.
        assert nearest < 0.13 * np.linalg.norm(p[:3]) / 10.0 + 0.05


def test_unproject_drops_empty_and_out_of_range_values():
    image = np.full((2, 64, 1024), EMPTY)
    image[0, 0, :4] = [1.0, 1.01, 0.01, 0.5]
    back = HDL64.unproject(image)
    assert back.shape == (2, 4)
    assert back[:, 3].tolist() == [0.0, 0.0]  # the empty intensity -1 becomes 0


def test_unproject_refuses_an_image_of_another_shape():
    with pytest.raises(ProjectionError, match="2 x 64 x 1024, got 2 x 32 x 480"):
        HDL64.unproject(np.zeros((2, 32, 480), np.float32))


def test_presets_match_the_rust_numbers_and_bad_parameters_are_refused():
    assert dataclasses.astuple(Projection.preset("vls128")) == (
        "vls128",
        15.0,
        -25.0,
        128,
        2048,
        2.0,
        200.0,
        255.0,
    )
    assert dataclasses.astuple(Projection.preset("os1-64")) == (
        "os1-64",
        16.6,
        -16.6,
        64,
        1024,
        1.0,
        120.0,
        255.0,
    )
    assert dataclasses.astuple(HDL64) == ("hdl64", 3.0, -25.0, 64, 1024, 2.0, 80.0, 1.0)
    hdl32, vlp16 = Projection.preset("hdl32"), Projection.preset("vlp16")
    assert dataclasses.astuple(hdl32) == ("hdl32", 10.67, -30.67, 32, 1024, 1.0, 100.0, 255.0)
    assert dataclasses.astuple(vlp16) == ("vlp16", 15.0, -15.0, 16, 1024, 1.0, 100.0, 255.0)
    with pytest.raises(ProjectionError, match="unknown sensor 'vlp32'"):
        Projection.preset("vlp32")
    with pytest.raises(ProjectionError, match="fov_down_deg < fov_up_deg"):
        dataclasses.replace(HDL64, fov_up_deg=-30.0)
    with pytest.raises(ProjectionError, match="r_min < r_max"):
        dataclasses.replace(HDL64, r_max=1.0)
