import math

import numpy as np
import pytest

from itdnet_training.metrics import f1_max, fss, place_recognition, protocol, rank, recall_curve, ssim
from itdnet_training.pose import positives

# Five database places on a line and four queries (descriptors in 2-D, distances by hand).
DATABASE = np.array([[0.0, 0], [1, 0], [2, 0], [3, 0], [4, 0]])
QUERIES = np.array(
    [
        [0.1, 0.0],  # true match 0, nearest 0 at 0.1: correct
        [1.2, 0.0],  # true match 2, nearest 1 at 0.2 (wrong), then 2 at 0.8
        [3.0, 0.5],  # no true match, nearest 3 at 0.5
        [4.0, 0.3],  # true match 4, nearest 4 at 0.3: correct
    ]
)
TRUTH = np.zeros((4, 5), dtype=bool)
TRUTH[0, 0] = TRUTH[1, 2] = TRUTH[3, 4] = True
ELIGIBLE = np.ones((4, 5), dtype=bool)


def test_recalls_of_a_hand_made_case():
    result = place_recognition(QUERIES, DATABASE, ELIGIBLE, TRUTH, curve=5)
    # Three queries count (query 2 has no true match); queries 0 and 3 are right at once,
    # query 1 at its second neighbour.
    assert result["queries_counted"] == 3 and result["queries_searched"] == 4
    assert result["recall@1"] == pytest.approx(2 / 3)
    assert result["recall_curve"] == pytest.approx([2 / 3, 1, 1, 1, 1])
    assert result["recall@5"] == 1.0
    # 1 % of 5 entries, rounded up: the top 1.
    assert result["top_one_percent"] == 1 and result["recall@1%"] == pytest.approx(2 / 3)


def test_f1max_sweeps_the_top1_distance_with_overlaptransformers_rules():
    # Top-1 distances 0.1 (TP if accepted), 0.2 (FP), 0.5 (FP, no match), 0.3 (TP).
    # t = 0.1: TP 1, FP 0, FN 2 -> 0.5; t = 0.2: TP 1, FP 1, FN 1 (query 1 was accepted,
    # wrongly: a FP, not a FN) -> 0.5; t = 0.3: TP 2, FP 1, FN 0 -> 0.8; t = 0.5: 4/6.
    result = place_recognition(QUERIES, DATABASE, ELIGIBLE, TRUTH)
    assert result["f1max"] == pytest.approx(0.8)
    assert result["threshold"] == pytest.approx(0.3)


def test_f1max_accepts_all_equal_distances_together():
    # Two queries at the same distance, one right, one wrong: no threshold takes only the
    # right one, so the best is both: TP 1, FP 1, FN 0 -> 2/3.
    f1, threshold = f1_max(np.array([0.5, 0.5]), np.array([True, False]), np.array([True, False]))
    assert (f1, threshold) == (pytest.approx(2 / 3), 0.5)
    assert f1_max(np.array([0.5]), np.array([False]), np.array([True])) == (0.0, -math.inf)


def test_ranking_breaks_ties_by_database_index_and_skips_ineligible_entries():
    database = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    eligible = np.array([[True, True, True], [False, True, True]])
    indices, distances = rank(np.array([[1.0, 0.0], [1.0, 0.0]]), database, eligible, k=4)
    assert indices.tolist() == [[0, 2, 1, -1], [2, 1, -1, -1]]
    assert distances[0, :3] == pytest.approx([0, 0, math.sqrt(2)])
    assert np.isinf(distances[1, 2:]).all()


def test_same_sequence_protocol_excludes_recent_frames_as_pose_positives_does():
    # A loop: frames 0..9 along x and back, so frame 9 is back at frame 0's place.
    positions = np.array([[x, 0.0, 0.0] for x in (0, 10, 20, 30, 40, 50, 40, 30, 20, 1)])
    eligible, truth = protocol(positions, positions, radius=5.0, exclude_recent=2)
    assert eligible[9].tolist() == [True] * 7 + [False] * 3  # j < 9 - 2
    assert np.nonzero(truth[9])[0].tolist() == [0]
    assert np.nonzero(truth[7])[0].tolist() == [3]  # 30 m again; frame 7 may see j < 5
    assert not truth[6].any()  # 40 m, but frame 4 is only 2 frames back
    assert [np.nonzero(t)[0].tolist() for t in truth] == [m.tolist() for m in positives(positions, 5.0, 2)]
    # No frame can precede the first ones: they are not searched.
    result = place_recognition(np.eye(10), np.eye(10), eligible, truth)
    assert result["queries_searched"] == 7 and result["queries_counted"] == 3


def test_recall_is_nan_without_any_counted_query():
    assert np.isnan(recall_curve(np.zeros((2, 3), dtype=int), np.zeros((2, 4), dtype=bool), 3)).all()


def test_ssim_of_an_image_with_itself_is_one_and_of_constants_follows_the_formula():
    rng = np.random.default_rng(0)
    image = rng.uniform(-1, 1, size=(2, 2, 16, 64))
    assert ssim(image, image) == pytest.approx(1.0)
    # Constant images a and b: no variance, so SSIM = (2ab + C1) / (a^2 + b^2 + C1).
    a, b, c1 = 0.2, 0.6, (0.01 * 2.0) ** 2
    expected = (2 * a * b + c1) / (a * a + b * b + c1)
    assert ssim(np.full((2, 16, 16), a), np.full((2, 16, 16), b)) == pytest.approx(expected)
    with pytest.raises(ValueError, match="different shapes"):
        ssim(image, image[:1])


def test_ssim_of_many_images_is_the_mean_of_each_images_ssim():
    # More channel images than one convolution takes (SSIM_CHUNK): the chunks must add up.
    rng = np.random.default_rng(1)
    restored, clean = rng.uniform(-1, 1, size=(2, 20, 2, 16, 32))
    each = [ssim(restored[i, c], clean[i, c]) for i in range(20) for c in range(2)]
    assert ssim(restored, clean) == pytest.approx(np.mean(each), abs=1e-12)


def test_fss_is_the_mean_cosine_between_restored_and_clean_descriptors():
    restored = np.array([[1.0, 0.0], [0.0, 2.0], [3.0, 3.0]])
    clean = np.array([[2.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    assert fss(restored, clean) == pytest.approx((1.0 + 0.0 + math.sqrt(0.5)) / 3)


def test_recent_frames_are_counted_in_frame_numbers_for_strided_extracts():
    # Every 10th frame: frames 0, 10, 20, 30; with 15 excluded, frame 30 may see 0 and 10.
    positions = np.zeros((4, 3))
    eligible, _ = protocol(positions, positions, 5.0, exclude_recent=15, frames=np.array([0, 10, 20, 30]))
    assert eligible[3].tolist() == [True, True, False, False]


def test_threshold_at_precision_is_the_farthest_distance_where_accepted_matches_stay_right():
    from itdnet_training.metrics import threshold_at_precision

    distances = np.array([0.1, 0.2, 0.3, 0.4, 0.5, 0.6])
    correct = np.array([True, False, True, True, True, False])
    # Accepting up to 0.5 keeps 4 of 5 right (0.8); up to 0.6, 4 of 6; up to 0.1, 1 of 1.
    assert threshold_at_precision(distances, correct, 0.8) == 0.5
    assert threshold_at_precision(distances, correct, 0.95) == 0.1
    assert threshold_at_precision(distances, ~correct & False, 0.95) is None
    # Ties are accepted together: a threshold never splits equal distances.
    assert threshold_at_precision(np.array([0.1, 0.1]), np.array([True, False]), 0.95) is None


def test_distance_to_clean_is_the_grids_at_their_best_shift_or_else_the_descriptors():
    from itdnet_training.metrics import to_clean

    rng = np.random.default_rng(0)
    grids = rng.normal(size=(3, 2, 8)).astype(np.float32)
    grids /= np.linalg.norm(grids.reshape(3, -1), axis=1)[:, None, None]
    turned = np.roll(grids, 3, axis=-1)  # the same places, the sensor turned
    assert to_clean(None, None, turned, grids) == pytest.approx(0.0, abs=1e-3)
    other = np.roll(grids, 1, axis=0)
    assert to_clean(None, None, other, grids) > 0.5
    descriptors = np.eye(3, dtype=np.float32)
    assert to_clean(descriptors, np.roll(descriptors, 1, axis=0), None, None) == pytest.approx(math.sqrt(2))
