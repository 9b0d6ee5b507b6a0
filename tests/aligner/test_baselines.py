"""Baselines on synthetic routes with a known offset and speed ratio, plus their building blocks."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from aligner.baselines import BaselineError, available, matches_from_scores, run_baseline
from aligner.baselines import seqslam as S
from aligner.baselines.ablem import sequence_distances
from aligner.descriptors import get_extractor
from aligner.descriptors.binary import hamming, illumination_invariant, ldb, xor_byte_distance
from aligner.descriptors.thumbnail import patch_normalise
from aligner.metrics import GroundTruth, summary


def route(places: int = 260, dim: int = 64, seed: int = 0) -> np.ndarray:
    """Descriptors along a route: white noise smoothed over ~2 places (neighbours look alike)."""
    f = gaussian_filter1d(np.random.default_rng(seed).standard_normal((places, dim)), 2.0, axis=0)
    return f / f.std()


def at(f: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The route's descriptor at fractional places ``s`` (linear interpolation)."""
    i = np.floor(s).astype(int)
    w = (s - i)[:, None]
    return (1 - w) * f[i] + w * f[np.minimum(i + 1, len(f) - 1)]


def traversal(offset: float, speed: float, noise: float, seed: int = 1, m_ref: int = 220):
    """Reference frame r is place r; test frame j is place offset + speed * j, plus noise."""
    f = route()
    rng = np.random.default_rng(seed)
    m = int((200 - offset) / speed)
    s = offset + speed * np.arange(m)
    return at(f, s) + noise * rng.standard_normal((m, f.shape[1])), at(f, np.arange(float(m_ref))), s


def fitted_line(m, j_true: np.ndarray) -> tuple[float, float]:
    """Slope and intercept of best_frame against j over the matched frames (robust: median)."""
    j = np.arange(m.num_queries)
    ok = m.best_frame >= 0
    slope = np.median((m.best_frame[ok][20:] - m.best_frame[ok][:-20]) / 20.0)
    return float(slope), float(np.median(m.best_frame[ok] - slope * j[ok]))


# -- SeqSLAM -----------------------------------------------------------------------------
@pytest.mark.parametrize("offset,speed", [(7.0, 1.0), (0.0, 1.2), (3.0, 0.85)])
def test_seqslam_recovers_offset_and_speed_where_single_frames_fail(offset, speed):
    test, ref, s = traversal(offset, speed, noise=3.0)
    m = run_baseline("seqslam", test, [ref])
    # OpenSeqSLAM answers no frame whose sequence runs off the test's ends: ds/2 = 5 at each
    assert np.all(m.best_frame[:5] < 0) and np.all(m.best_frame[-5:] < 0) and np.all(m.best_frame[5:-5] >= 0)
    inner = slice(5, -5)
    gt = GroundTruth.from_frames(np.round(s[inner]).astype(int)[None], tolerance=2)
    seq = float(np.mean(np.abs(m.best_frame[inner] - np.round(s[inner])) <= 2))
    nn = summary(run_baseline("nearest", test[inner], [ref]), gt)
    # measured on the answered frames: SeqSLAM 0.90-0.94, nearest neighbour 0.51-0.62
    assert seq >= 0.88
    assert seq >= nn["recall@1"] + 0.2
    slope, intercept = fitted_line(m, s)
    assert slope == pytest.approx(speed, abs=0.03)
    assert intercept == pytest.approx(offset, abs=1.0)


def test_seqslam_sequence_scores_match_a_brute_force_sum():
    rng = np.random.default_rng(3)
    dd = rng.random((30, 25))
    t = S.sequence_offsets(10, "centred")
    vs = S.velocities(S.default_conf)
    got = S.sequence_scores(dd, t, vs)
    for r, j in [(12, 12), (15, 10), (0, 3), (29, 20), (5, 24)]:
        sums = []
        for v in vs:
            tot = 0.0
            for dt in t:
                rr, jj = r + int(np.round(v * dt)), j + dt
                if not 0 <= jj < 25:
                    continue  # clipped sequence: missing test frames are dropped
                tot += dd[rr, jj] if 0 <= rr < 30 else np.inf
            sums.append(tot)
        assert got[r, j] == pytest.approx(min(sums))


def test_seqslam_contrast_enhancement_and_ratio():
    rng = np.random.default_rng(4)
    d = rng.random((40, 7))
    dd = S.enhance_contrast(d, 10)
    # by hand: each entry standardised over rows i-5..i+5 of its column (clipped), min shifted to 0
    z = np.array([[(d[i, c] - d[max(0, i - 5) : i + 6, c].mean()) / d[max(0, i - 5) : i + 6, c].std(ddof=1)
                   for c in range(7)] for i in range(40)])
    np.testing.assert_allclose(dd, z - z.min(), atol=1e-9)
    # ratio: best 1.0 at row 10; rival outside +-5 rows is 4.0 (the 2.0 at row 13 is inside)
    s = np.full((30, 1), 8.0)
    s[10, 0], s[13, 0], s[22, 0] = 1.0, 2.0, 4.0
    ratio = S.ratio_scores(s, None, 10)
    assert ratio[10, 0] == pytest.approx(0.25)


def test_seqslam_contrast_enhancement_is_switchable_and_on_by_default():
    assert S.default_conf["contrast_enhancement"] is True  # OpenSeqSLAM's default
    test, ref, _ = traversal(0.0, 1.0, noise=3.0)
    t = S.sequence_offsets(10, "openseqslam")
    offs = S.trajectory_offsets(t, S.velocities(S.default_conf), "openseqslam")
    d = S.difference_matrix(test, ref)
    for on, dd in ((True, S.enhance_contrast(d, 10)), (False, d)):
        m = run_baseline("seqslam", test, [ref], {"contrast_enhancement": on})
        expect = S.ratio_scores(S.sequence_scores(dd, t, None, offs, "unmatched"), None, 10).min(axis=0)
        np.testing.assert_allclose(m.local_cost[0], expect)


def test_seqslam_window_limits_the_match_but_not_the_rival():
    test, ref, s = traversal(0.0, 1.0, noise=3.0)
    m = run_baseline("seqslam", test, [ref], {"k_max": 2})
    ok = m.best_frame >= 0
    assert np.all(np.abs(m.best_frame[ok] - np.arange(m.num_queries)[ok]) <= 2)
    # ratios stay below 1 (a real rival exists outside the window) for most frames
    assert np.median(m.score) < 1.0


# -- ABLE-M ------------------------------------------------------------------------------
def binary_traversal(offset: float, speed: float, flip: float, seed: int = 1):
    f = route()
    rng = np.random.default_rng(seed)
    m = int((200 - offset) / speed)
    s = offset + speed * np.arange(m)
    bits = at(f, s) > 0
    bits ^= rng.random(bits.shape) < flip
    return np.packbits(bits, axis=1), np.packbits(at(f, np.arange(220.0)) > 0, axis=1), s


@pytest.mark.parametrize("offset,speed", [(7.0, 1.0), (0.0, 1.1)])
@pytest.mark.parametrize("distance", ["bits", "xor-bytes"])
def test_ablem_recovers_offset_and_speed_where_single_frames_fail(offset, speed, distance):
    test, ref, s = binary_traversal(offset, speed, flip=0.3)
    gt = GroundTruth.from_frames(np.round(s).astype(int)[None], tolerance=2)
    conf = {"descriptor_conf": {}, "distance": distance}
    able = summary(run_baseline("ablem", test, [ref], conf), gt)
    nn = summary(run_baseline("nearest", test, [ref], {"descriptor": "able"}), gt)
    # measured: ABLE-M 0.99-1.0 counting bits, 0.91-0.93 summing XOR bytes (OpenABLE's default,
    # where a flipped bit weighs 1..128 by its place); nearest neighbour (bits, one frame) 0.75
    if distance == "bits":
        assert able["recall@1"] >= 0.95
    assert able["recall@1"] >= nn["recall@1"] + 0.15
    slope, intercept = fitted_line(run_baseline("ablem", test, [ref], conf), s)
    assert slope == pytest.approx(speed, abs=0.03)
    # measured intercept error: <= 1 frame counting bits, 1.1 summing XOR bytes at speed 1.1
    assert intercept == pytest.approx(offset, abs=1.0 if distance == "bits" else 1.5)


def test_ablem_extra_velocities_help_at_a_large_speed_ratio():
    test, ref, s = binary_traversal(0.0, 1.2, flip=0.3)
    gt = GroundTruth.from_frames(np.round(s).astype(int)[None], tolerance=2)
    one = summary(run_baseline("ablem", test, [ref], {"descriptor_conf": {}}), gt)["recall@1"]
    many = summary(run_baseline("ablem", test, [ref], {"descriptor_conf": {}, "velocities": (1.0, 1.1, 1.2, 1.3)}), gt)
    assert many["recall@1"] > one


def test_hamming_counts_bits_not_byte_values():
    a = np.array([[0b11110000, 0x01, 0x00]], dtype=np.uint8)
    b = np.array([[0b00001111, 0x80, 0x00], [0b11110000, 0x01, 0xFF]], dtype=np.uint8)
    # XOR bytes 0xFF, 0x81, 0x00 -> 8 + 2 bits; the second differs in one byte of 8 bits
    assert hamming(a, b).tolist() == [[10, 8]]
    # one bit worth 128 as a byte value vs three bits worth 1 each: counting bits prefers the one bit
    q = np.zeros((1, 4), dtype=np.uint8)
    ref = np.array([[0x80, 0, 0, 0], [0x01, 0x01, 0x01, 0]], dtype=np.uint8)
    m = run_baseline("ablem", q, [ref], {"descriptor_conf": {}, "L": 1, "distance": "bits"})
    assert m.best_frame.tolist() == [0] and m.score.tolist() == [1.0]
    # OpenABLE's hamming_matching sums the XOR bytes instead (128 against 3): ABLE-M's default.
    # L = 1 with OpenABLE's L + 1 frames: a single frame has one pair, scaled by L / 1
    m = run_baseline("ablem", q, [ref], {"descriptor_conf": {}, "L": 1})
    assert m.best_frame.tolist() == [1] and m.score.tolist() == [3.0]
    assert xor_byte_distance(a, b).tolist() == [[0xFF + 0x81, 0xFF]]


def test_ablem_sequence_distance_sums_the_last_L_pairs():
    h = np.random.default_rng(5).integers(0, 50, size=(30, 30)).astype(float)
    got = sequence_distances(h, 4)
    assert got[10, 12] == pytest.approx(sum(h[10 - t, 12 - t] for t in range(4)))
    # fewer than L pairs at the start: the available ones, scaled by L / available (OpenABLE)
    assert got[1, 5] == pytest.approx((h[1, 5] + h[0, 4]) * 4 / 2)
    # OpenABLE's loop sums L + 1 pairs (k = L .. 0) and still scales short sums to L
    plus = sequence_distances(h, 4, frames=5)
    assert plus[10, 12] == pytest.approx(sum(h[10 - t, 12 - t] for t in range(5)))
    assert plus[3, 5] == pytest.approx(sum(h[3 - t, 5 - t] for t in range(4)) * 4 / 4)
    assert plus[1, 5] == pytest.approx((h[1, 5] + h[0, 4]) * 4 / 2)


def test_ablem_illumination_invariance_needs_colour():
    grey = np.zeros((5, 32, 32), dtype=np.uint8)
    with pytest.raises(ValueError, match="colour"):
        run_baseline("ablem", grey, [grey])


# -- descriptors -------------------------------------------------------------------------
def test_illumination_invariant_image_ignores_a_global_brightness_change():
    rng = np.random.default_rng(6)
    rgb = rng.integers(60, 250, size=(40, 40, 3)).astype(np.uint8)
    darker = (rgb.astype(float) * 0.5).round().astype(np.uint8)
    a = illumination_invariant(rgb).astype(int)
    b = illumination_invariant(darker).astype(int)
    # rounding the halved channels moves logs slightly; the grey image itself halves
    assert np.abs(a - b).mean() < 2.0
    assert np.abs(rgb.mean(-1) - darker.mean(-1)).mean() > 40


def test_ldb_ignores_a_brightness_offset_and_has_1386_bits():
    rng = np.random.default_rng(7)
    img = gaussian_filter1d(rng.random((2, 64, 64)) * 200, 3, axis=1).astype(np.uint8)
    a = ldb(img)
    assert a.shape == (2, 3 * (6 + 36 + 120 + 300))
    np.testing.assert_array_equal(a, ldb(img + np.uint8(30)))
    d = get_extractor("able", {"layout": "whole-patch"})(img)
    assert d.dtype == np.uint8 and d.shape == (2, 174)


def test_seqslam_thumbnail_patches_are_normalised():
    rng = np.random.default_rng(8)
    img = rng.integers(0, 255, size=(3, 90, 160)).astype(np.uint8)
    d = get_extractor("seqslam", {"quantise": False})(img).reshape(3, 32, 64)
    p = d.reshape(3, 4, 8, 8, 8)
    np.testing.assert_allclose(p.mean(axis=(2, 4)), 127.0, atol=1e-4)
    np.testing.assert_allclose(p.std(axis=(2, 4), ddof=1), 1.0, atol=1e-4)
    q = get_extractor("seqslam")(img)
    assert q.shape == (3, 2048) and np.all(q == np.round(q))  # OpenSeqSLAM rounds z
    flat = patch_normalise(np.full((1, 8, 8), 9, dtype=np.uint8), 8)
    assert np.all(flat == 127.0)


# -- nearest, random, best over references --------------------------------------------------
def test_nearest_respects_its_search_window():
    rng = np.random.default_rng(9)
    ref = rng.standard_normal((50, 16))
    test = ref[:40] + 0.01 * rng.standard_normal((40, 16))
    test[10] = ref[45]  # frame 10 looks exactly like reference frame 45, out of a +-5 window
    whole = run_baseline("nearest", test, [ref])
    windowed = run_baseline("nearest", test, [ref], {"k_max": 5})
    assert whole.best_frame[10] == 45
    assert abs(windowed.best_frame[10] - 10) <= 5
    np.testing.assert_array_equal(windowed.best_frame[:10], np.arange(10))
    assert whole.ranked_frame.shape == (40, 10) and whole.ranked_frame[0, 0] == whole.best_frame[0]


def test_best_over_references_picks_the_cleaner_reference():
    test, ref, s = traversal(0.0, 1.0, noise=1.0)
    noisy = ref + 3.0 * np.random.default_rng(10).standard_normal(ref.shape)
    m = run_baseline("seqslam", test, [noisy, ref])
    assert m.local_frame.shape == (2, len(test))
    assert (m.best_ref == 1).mean() > 0.8
    single = run_baseline("seqslam", test, [ref])
    np.testing.assert_array_equal(m.local_frame[1], single.local_frame[0])


def test_random_window_is_the_windows_accuracy_and_seeded():
    gt = GroundTruth.identity(2000, 1, tolerance=3)
    m = run_baseline("random", 2000, [2000], {"k_max": 5, "seed": 1})
    acc = summary(m, gt)["recall@1"]
    assert acc == pytest.approx(7 / 11, abs=0.03)
    assert np.all(np.abs(m.best_frame - np.arange(2000)) <= 5)
    again = run_baseline("random", 2000, [2000], {"k_max": 5, "seed": 1})
    other = run_baseline("random", 2000, [2000], {"k_max": 5, "seed": 2})
    np.testing.assert_array_equal(m.best_frame, again.best_frame)
    assert not np.array_equal(m.best_frame, other.best_frame)


def test_matches_from_scores_handles_empty_windows_and_lengths():
    a = np.array([[0.5, 0.1], [0.2, 0.9]])  # (m_ref=2, m=2)
    b = np.array([[0.3, 0.05]])  # shorter reference
    m = matches_from_scores("x", [a, b], None, 3, {})
    assert m.best_ref.tolist() == [0, 1] and m.best_frame.tolist() == [1, 0]
    # reference 0's frame 1 is within the suppression tolerance of its frame 0: no third place
    assert m.ranked_ref[1].tolist() == [1, 0, -1] and m.ranked_frame[1].tolist() == [0, 0, -1]
    none = matches_from_scores("x", [np.full((2, 2), np.inf)], None, 1, {})
    assert none.best_ref.tolist() == [-1, -1] and np.all(np.isinf(none.score))


def test_bad_input_is_named():
    x = np.zeros((10, 8), dtype=np.float32)
    with pytest.raises(BaselineError, match="unknown baseline 'sqeslam'"):
        run_baseline("sqeslam", x, [x])
    with pytest.raises(BaselineError, match="unknown option.*'dss'"):
        run_baseline("seqslam", x, [x], {"dss": 3})
    with pytest.raises(BaselineError, match="k_max"):
        run_baseline("nearest", x, [x], {"k_max": -1})
    with pytest.raises(BaselineError, match="reference 0 descriptors have 9 values"):
        run_baseline("nearest", x, [np.zeros((10, 9), np.float32)])
    with pytest.raises(BaselineError, match="no reference"):
        run_baseline("ablem", x, [])
    with pytest.raises(BaselineError, match="sequence must be"):
        run_baseline("seqslam", x, [x], {"sequence": "ahead"})
    assert available() == ["ablem", "dag", "diagonal", "nearest", "random", "seqslam"]
