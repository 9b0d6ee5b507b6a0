"""SeqSLAM's OpenSeqSLAM configuration, step by step, on inputs small enough to check by hand."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

from aligner.baselines import BaselineError, run_baseline
from aligner.baselines import seqslam as S
from aligner.descriptors import get_extractor
from aligner.descriptors.thumbnail import patch_normalise


def test_the_default_is_openseqslams_published_parameters():
    c = S.default_conf
    assert S.DEFAULT_CONF == "openseqslam" and c == S.confs["openseqslam"]
    # defaultParameters.m: ds 10, vmin 0.8, vmax 1.2, contrastEnhancement.R 10, Rwindow 10
    assert (c["ds"], c["v_min"], c["v_max"], c["contrast_window"], c["rwindow"]) == (10, 0.8, 1.2, 10, 10)
    assert (c["sequence"], c["ends"], c["v_step"], c["k_max"], c["descriptor"]) == (
        "openseqslam", "unmatched", None, None, "seqslam")
    np.testing.assert_allclose(S.velocities(c), [0.8, 0.9, 1.0, 1.1, 1.2])


def test_patch_normalisation_by_hand():
    # one 8x8 patch, half 0 and half 2: mean 1, sample std sqrt(64/63), z = -+0.992 -> 126 / 128
    p = np.zeros((1, 8, 8), np.uint8)
    p[0, 4:] = 2
    np.testing.assert_array_equal(patch_normalise(p, 8)[0, :4], 126.0)
    np.testing.assert_array_equal(patch_normalise(p, 8)[0, 4:], 128.0)
    np.testing.assert_allclose(patch_normalise(p, 8, quantise=False)[0, 0, 0], 127 - np.sqrt(63 / 64))
    # a 64x32 frame is not resized: the extractor's rows are its patches, row-major
    frame = np.zeros((1, 32, 64), np.uint8)
    frame[0, 4:8, :8] = 2
    d = get_extractor("seqslam")(frame).reshape(32, 64)
    assert d[0, 0] == 126.0 and d[7, 7] == 128.0 and np.all(d[8:] == 127.0) and np.all(d[:, 8:] == 127.0)


def test_contrast_enhancement_by_hand():
    # window 2: rows i-1 .. i+1 (clipped); sample std; then the minimum shifted to 0
    d = np.array([[0.0], [0.0], [0.0], [3.0]])
    z = [0.0, 0.0, -1 / np.sqrt(3), 1.5 / np.sqrt(4.5)]  # rows 0, 1: a flat window gives 0
    np.testing.assert_allclose(S.enhance_contrast(d, 2)[:, 0], np.array(z) + 1 / np.sqrt(3))


def test_openseqslam_trajectories_by_hand():
    t = S.sequence_offsets(10, "openseqslam")
    np.testing.assert_array_equal(t, np.arange(-5, 6))
    offs = S.trajectory_offsets(t, np.array([0.8, 1.0, 1.2]), "openseqslam")
    # start at s = r - 5, then floor(v k) for k = 0..10: passes beside (r, j) unless v = 1
    np.testing.assert_array_equal(offs, [
        [-5, -5, -4, -3, -2, -1, -1, 0, 1, 2, 3],   # v = 0.8
        [-5, -4, -3, -2, -1, 0, 1, 2, 3, 4, 5],     # v = 1.0
        [-5, -4, -3, -2, -1, 1, 2, 3, 4, 5, 7],     # v = 1.2
    ])
    # the project's earlier layout: centred on the candidate, round(v t)
    np.testing.assert_array_equal(S.trajectory_offsets(t, np.array([1.2]), "centred")[0],
                                  [-6, -5, -4, -2, -1, 0, 1, 2, 4, 5, 6])


def openseqslam_find_matches(dd: np.ndarray, ds: int, vmin: float, vmax: float, rwindow: int):
    """doFindMatches.m's loop, translated line by line (0-based): match and ratio per test frame."""
    n_ref, m = dd.shape
    moves = np.arange(vmin * ds, vmax * ds + 1e-9, 1.0)
    v = moves / ds
    idx_add = np.floor(np.arange(ds + 1)[None, :] * v[:, None]).astype(int)
    padded = np.vstack([dd, np.full((1, m), np.inf)])  # the row of inf costs
    out = {}
    for n in range(ds // 2, m - ds // 2):
        x = np.arange(n - ds // 2, n + ds // 2 + 1)
        score = np.array([np.min(padded[np.minimum(idx_add + s, n_ref), x].sum(axis=1)) for s in range(n_ref)])
        best = int(np.argmin(score))
        window = np.arange(max(0, best - rwindow // 2), min(n_ref, best + rwindow // 2 + 1))
        second = np.min(np.delete(score, window))
        out[n] = (best + ds // 2, score[best] / second)
    return out


def test_trajectory_scores_and_ratio_match_openseqslams_loop():
    rng = np.random.default_rng(3)
    x, y = rng.random((25, 6)), rng.random((40, 6))
    conf = S.default_conf
    got = S.score_matrix(x, y, conf)
    expect = openseqslam_find_matches(got["DD"], 10, 0.8, 1.2, 10)
    ratio = got["ratio"]
    assert set(expect) == set(range(5, 20))
    for n, (frame, r) in expect.items():
        assert int(np.argmin(ratio[:, n])) == frame
        assert ratio[frame, n] == pytest.approx(r, rel=1e-12)
    # the ends are unmatched: no finite score in the first and last ds/2 columns
    assert np.all(np.isinf(got["S"][:, :5])) and np.all(np.isinf(got["S"][:, 20:]))
    m = run_baseline("seqslam", x, [y])
    assert m.best_frame[:5].tolist() == [-1] * 5 and m.best_frame[20:].tolist() == [-1] * 5
    assert m.best_frame[5:20].tolist() == [expect[n][0] for n in range(5, 20)]
    # the declined frames still rank candidates (recall@K) from their clipped sequences, after an empty first
    ends = np.r_[0:5, 20:25]
    assert np.all(m.ranked_ref[ends, 0] == -1) and np.all(m.ranked_ref[ends, 1:4] >= 0)
    np.testing.assert_array_equal(m.ranked_frame[5:20, 0], m.best_frame[5:20])
    assert m.info["conf"] == "openseqslam" and m.info["ds_used"] == 10


def retimed(noise: float, seed: int = 2):
    """Reference frame r shows place r; the test runs at 0.85 then 1.15 places a frame (smoothly)."""
    rng = np.random.default_rng(seed)
    places = gaussian_filter1d(rng.standard_normal((320, 48)), 2.0, axis=0)
    places /= places.std()
    speed = 1.0 + 0.15 * np.tanh((np.arange(240) - 120) / 15.0)
    s = 4.0 + np.concatenate([[0.0], np.cumsum(speed)[:-1]])
    i = np.floor(s).astype(int)
    w = (s - i)[:, None]
    test = (1 - w) * places[i] + w * places[i + 1] + noise * rng.standard_normal((len(s), 48))
    return test, places, s


def test_a_retimed_sequence_is_found():
    test, ref, s = retimed(noise=2.0)
    m = run_baseline("seqslam", test, [ref])
    inner = slice(5, -5)
    err = np.abs(m.best_frame[inner] - np.round(s[inner]))
    nearest = run_baseline("nearest", test, [ref])
    nn = np.mean(np.abs(nearest.best_frame[inner] - np.round(s[inner])) <= 2)
    assert np.mean(err <= 2) >= 0.93 and np.mean(err <= 2) >= nn + 0.15  # measured: 0.97 against 0.73
    # the earlier configuration answers every frame, the ends included
    prev = run_baseline("seqslam", test, [ref], S.confs["project-previous"])
    assert prev.info["conf"] == "project-previous" and np.all(prev.best_frame >= 0)


def test_odd_ds_is_made_even_and_velocities_step_by_one_over_ds():
    conf = {**S.default_conf, "ds": 5}
    assert S.even_ds(5, "openseqslam") == 6 and S.even_ds(5, "centred") == 5
    # moves 4.8, 5.8, 6.8 of ds = 6 (vskip is not read)
    np.testing.assert_allclose(S.velocities(conf), [0.8, 5.8 / 6, 6.8 / 6])
    x = np.random.default_rng(1).random((30, 4))
    m = run_baseline("seqslam", x, [x], {"ds": 5})
    assert m.info["ds_used"] == 6 and (m.best_frame < 0).sum() == 6


@pytest.mark.parametrize("conf,message", [
    ({"ds": 0}, "ds must be an integer >= 1"),
    ({"ds": 2.5}, "ds must be an integer >= 1"),
    ({"contrast_window": 1}, "contrast_window must be an integer >= 2"),
    ({"rwindow": -1}, "rwindow must be an integer >= 0"),
    ({"v_min": 1.3}, "need 0 < v_min <= v_max"),
    ({"v_min": 0.0}, "need 0 < v_min <= v_max"),
    ({"v_step": 0.0}, "v_step must be > 0 or None"),
    ({"sequence": "ahead"}, "sequence must be one of"),
    ({"ends": "drop"}, "ends must be one of"),
    ({"window": 3}, "unknown option.*'window'"),
])
def test_bad_parameters_are_refused_by_name(conf, message):
    x = np.zeros((20, 4), np.float32)
    with pytest.raises(BaselineError, match=message):
        run_baseline("seqslam", x, [x], conf)


def write_pair(root, n: int = 40, seed: int = 5):
    """A tiny summer/winter pair of 64x32 PNGs: winter = summer plus noise (truth: same index)."""
    import cv2

    rng = np.random.default_rng(seed)
    frames = gaussian_filter1d(rng.random((n + 20, 32, 64)) * 255, 2.0, axis=0)[10:-10]
    for season, noise in (("summer", 0), ("winter", 25)):
        (root / season).mkdir(parents=True)
        for i, f in enumerate(frames):
            im = np.clip(f + noise * rng.standard_normal(f.shape), 0, 255).astype(np.uint8)
            cv2.imwrite(str(root / season / f"images-{i:05d}.png"), im)


def test_compare_script_reads_the_reference_and_refuses_bad_files(tmp_path):
    import importlib
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    cs = importlib.import_module("compare_seqslam")
    write_pair(tmp_path / "data")
    ref = tmp_path / "ref.csv"
    # 40 frames: the first 10 unanswered (valid 0), 20 right, 10 three frames off -> 20 / 40
    rows = ["query,source_frame,best_reference,score,valid"]
    rows += [f"{q},{q},{q if q < 30 else q - 3},0.0,{int(q >= 10)}" for q in range(40)]
    ref.write_text("\n".join(rows) + "\n")
    rec = cs.main(tmp_path / "data", tmp_path / "out", [f"C++={ref}"])
    acc = rec["cases"]["synchronised"]["accuracy"]
    assert acc["C++ TimQuelch/seqslam: C++"] == 0.5
    assert rec["cases"]["synchronised"]["unmatched"]["openseqslam (default)"] == 10
    assert {p.name for p in (tmp_path / "out").iterdir()} == {"results.md", "results.json", "seqslam_paths.png"}
    bad = tmp_path / "bad.csv"
    bad.write_text("query,best_reference\n0,0\n")
    with pytest.raises(cs.CompareError, match="missing column.*source_frame"):
        cs.main(tmp_path / "data", tmp_path / "out2", [f"x={bad}"])
    with pytest.raises(cs.CompareError, match="expected LABEL=FILE"):
        cs.main(tmp_path / "data", tmp_path / "out2", [str(ref)])
    assert not (tmp_path / "out2").exists()  # refused before any work
    # OpenSeqSLAM's flat patches: a patch of 127s (z = 0 everywhere) becomes 0, others stay
    d = np.full((1, 32 * 64), 127.0, np.float32)
    d[0, 0] = 128.0
    z = cs.flat_patches_zero(d, (64, 32), 8).reshape(32, 64)
    assert z[0, 0] == 128.0 and z[0, 1] == 127.0 and np.all(z[:, 8:] == 0) and np.all(z[8:] == 0)
