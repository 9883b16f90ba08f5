import dataclasses
import shutil

import numpy as np
import pytest

from itdnet_training.data import ImageCache, Places, Split, View, crop_pair, mine
from itdnet_training.datasets import DatasetError, open_sequence
from itdnet_training.points import read
from itdnet_training.pose import read_kitti_protocol_positions
from itdnet_training.projection import Projection


def test_kitti_sequence_serves_the_frames_whose_scans_are_present(kitti):
    sequence = open_sequence("kitti", kitti, "00")
    assert len(sequence) == 2 and sequence.frames.tolist() == [0, 5]
    assert np.array_equal(
        sequence.positions, read_kitti_protocol_positions(kitti / "sequences" / "00")[[0, 5]]
    )
    scan = sequence[1]
    assert scan.points.shape[1] == 4 and scan.pose.shape == (4, 4)
    assert scan.time == pytest.approx(0.5184302)


def test_kitti_sequence_refuses_incomplete_folders(tmp_path, tiny_kitti):
    with pytest.raises(DatasetError, match="no velodyne"):
        open_sequence("kitti", tmp_path, "00")
    with pytest.raises(DatasetError, match="unknown dataset 'nuscenes'"):
        open_sequence("nuscenes", tmp_path, "00")
    clean, _ = tiny_kitti
    sequence = tmp_path / "sequences" / "00"
    sequence.mkdir(parents=True)
    for name in ("calib.txt", "times.txt"):
        (sequence / name).write_text((clean / "sequences" / "00" / name).read_text())
    (sequence / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    (sequence / "velodyne").mkdir()
    (sequence / "velodyne" / "000003.bin").write_bytes(np.zeros(8, dtype="<f4").tobytes())
    with pytest.raises(DatasetError, match="000003.bin has no pose"):
        open_sequence("kitti", tmp_path, "00")


def test_places_come_in_three_views_with_revisits_as_positives_and_labels_from_positions(tiny_kitti):
    clean, fog = tiny_kitti
    projection = Projection.preset("hdl64")
    sequences = open_sequence("kitti", clean, "00"), open_sequence("kitti", fog, "00")
    split = Split(*sequences, ImageCache(projection))
    positives, negatives = mine(split.positions, pos_m=10.0, neg_m=50.0)
    assert positives[0].tolist() == [7] and negatives[0].tolist() == [3, 4]
    assert positives[1].tolist() == [6] and negatives[1].tolist() == []
    places = Places([split], pos_m=10.0, neg_m=50.0, revisit_gap=2)
    views = places.draw(np.random.default_rng(0), 4)
    assert len(views) == 12
    for query, itself, positive in zip(views[::3], views[1::3], views[2::3], strict=True):
        assert query.degraded and not itself.degraded and not positive.degraded
        assert query.index == itself.index and positive.index in positives[query.index]
    # Frame 0's only positive, 7, lies more than 2 frames away: a revisit.
    assert places.revisits[0][0].tolist() == [7]
    positive, negative = places.pairs(
        [View(0, 0, True), View(0, 0, False), View(0, 7, False), View(0, 3, False)]
    )
    assert positive.tolist()[0] == [False, True, True, False] and negative.tolist()[0] == [
        False,
        False,
        False,
        True,
    ]
    # Degraded and clean images of a frame differ (the fog), and each is projected once.
    assert not np.array_equal(split.image(0, degraded=True), split.image(0, degraded=False))
    assert split.image(0, degraded=True) is split.image(0, degraded=True)


def test_hard_negatives_join_the_batch_as_places_of_their_own(tiny_kitti):
    clean, fog = tiny_kitti
    sequences = open_sequence("kitti", clean, "00"), open_sequence("kitti", fog, "00")
    split = Split(*sequences, ImageCache(Projection.preset("hdl64")))
    places = Places([split], pos_m=10.0, neg_m=50.0, revisit_gap=2)
    # The loop lies at 0, 20, 40, 60, 60, 40, 20, 0 m: only frames 3 and 4 lie beyond 50 m,
    # and only of frames 0 and 7. Every frame's nearest in descriptor space: 3, then 4.
    places.remember_neighbours([np.array([[3, 4]] * len(split))])
    rng, paired = np.random.default_rng(0), 0
    for _ in range(20):
        chosen = [v.index for v in places.draw(rng, 4)[::3]]
        for first, second in zip(chosen[::2], chosen[1::2], strict=True):
            if first in (0, 7):
                assert second in (3, 4)
                paired += 1
    assert paired > 0


def test_crops_cut_the_same_window_of_both_images():
    clean = np.arange(2 * 4 * 8, dtype=np.float32).reshape(2, 4, 8)
    rng = np.random.default_rng(1)
    for _ in range(10):
        a, b = crop_pair(clean + 100, clean, 2, 3, rng)
        assert a.shape == (2, 2, 3) and np.array_equal(a, b + 100)
    with pytest.raises(ValueError, match="does not fit"):
        crop_pair(clean, clean, 5, 3, rng)


def test_image_cache_on_disk_gives_back_the_projection_and_is_keyed_by_it(tmp_path, tiny_kitti):
    clean, _ = tiny_kitti
    scans = open_sequence("kitti", clean, "00").scans[:2]
    projection = Projection.preset("hdl64")
    ImageCache(projection, tmp_path).warm([(s, "kitti") for s in scans], workers=2)
    assert len(list(tmp_path.rglob("*.npy"))) == 2
    reread = ImageCache(projection, tmp_path)
    reread.warm([(s, "kitti") for s in scans], workers=2)  # from disk, no projection
    expected = projection.project(read(scans[0], "kitti"))
    assert np.array_equal(reread.get(scans[0]), expected)
    smaller = dataclasses.replace(projection, width=512)
    assert ImageCache(smaller, tmp_path).get(scans[0]).shape == (2, 64, 512)
    assert len(list(tmp_path.rglob("*.npy"))) == 3  # another projection, another folder


def test_a_scan_rendered_again_is_projected_again_not_read_from_the_disk_cache(tmp_path, tiny_kitti):
    clean, _ = tiny_kitti
    scan = tmp_path / "000000.bin"
    shutil.copy(open_sequence("kitti", clean, "00").scans[0], scan)
    projection = Projection.preset("hdl64")
    ImageCache(projection, tmp_path / "cache").get(scan)
    points = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
    points[::2].tofile(scan)  # another rendering: half the points
    again = ImageCache(projection, tmp_path / "cache").get(scan)
    assert np.array_equal(again, projection.project(read(scan, "kitti")))


def test_a_weather_tree_may_hold_a_subset_of_the_clean_frames_but_no_others(tmp_path, tiny_kitti):
    clean, fog = tiny_kitti
    subset = tmp_path / "subset"
    shutil.copytree(fog, subset)
    for frame in (1, 2, 5):
        (subset / "sequences" / "00" / "velodyne" / f"{frame:06d}.bin").unlink()
    cache = ImageCache(Projection.preset("hdl64"))
    split = Split(open_sequence("kitti", clean, "00"), open_sequence("kitti", subset, "00"), cache)
    assert split.frames.tolist() == [0, 3, 4, 6, 7]
    assert split.scan(1, degraded=False).name == split.scan(1, degraded=True).name == "000003.bin"
    expected = open_sequence("kitti", clean, "00").positions[[0, 3, 4, 6, 7]]
    assert np.array_equal(split.positions, expected)
    with pytest.raises(DatasetError, match="frame 1 has no clean scan"):
        Split(open_sequence("kitti", subset, "00"), open_sequence("kitti", fog, "00"), cache)
