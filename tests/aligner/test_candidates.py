"""Ranked candidates for recall@K: greedy top-K with suppression, and every method offering K."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter1d

import aligner
from aligner.baselines import run_baseline
from aligner.candidates import K, check_ranking, suppressed_top_k
from aligner.matches import Matches
from aligner.metrics import GroundTruth, recall_at_k


def _greedy(scores: list[np.ndarray], j: int, k: int, tol: int) -> list[tuple[int, int]]:
    # the definition, one query at a time: lowest (score, reference, frame) not yet suppressed
    left = {(i, f) for i, s in enumerate(scores) for f in range(s.shape[0]) if np.isfinite(s[f, j])}
    out = []
    while left and len(out) < k:
        i, f = min(left, key=lambda p: (scores[p[0]][p[1], j], p[0], p[1]))
        out.append((i, f))
        left -= {(a, b) for a, b in left if a == i and abs(b - f) <= tol}
    return out


@pytest.mark.parametrize("seed", range(20))
def test_suppressed_top_k_is_greedy_suppression_with_ties_to_the_lower_reference_and_frame(seed):
    rng = np.random.default_rng(seed)
    # few distinct values: ties everywhere; some inf (no candidate)
    scores = [rng.integers(0, 4, size=(int(n), 6)).astype(float) for n in rng.integers(1, 15, size=int(rng.integers(1, 4)))]
    for s in scores:
        s[rng.random(s.shape) < 0.2] = np.inf
    k, tol = int(rng.integers(1, 8)), int(rng.integers(0, 3))
    rr, rf = suppressed_top_k(scores, k=k, tolerance=tol)
    for j in range(6):
        want = _greedy(scores, j, k, tol)
        got = [(int(a), int(b)) for a, b in zip(rr[j], rf[j]) if a >= 0]
        assert got == want
        assert (rr[j, len(got):] == -1).all() and (rf[j, len(got):] == -1).all()
    check_ranking(rr, rf, tol)


def test_a_forced_first_leads_and_suppresses_and_a_declined_query_keeps_rank_one_empty():
    s = np.array([[0.0, 5.0], [1.0, 5.0], [2.0, 5.0], [3.0, 5.0], [4.0, 5.0], [9.0, 0.0]])  # (6 frames, 2 queries)
    rr, rf = suppressed_top_k([s], np.array([0, -1]), np.array([3, -1]), k=3, tolerance=1)
    # query 0: frame 3 forced (not the argmin, frame 0); 2 and 4 suppressed by it
    assert rf[0].tolist() == [3, 0, 5] and rr[0].tolist() == [0, 0, 0]
    # query 1 declined (a DAG's hidden node): rank 1 empty, then its best frames
    assert rr[1].tolist() == [-1, 0, 0] and rf[1].tolist() == [-1, 5, 0]


def _route(seed: int, n: int) -> np.ndarray:
    return gaussian_filter1d(np.random.default_rng(seed).normal(size=(n, 32)), 2.0, axis=0) * 3


@pytest.fixture(scope="module")
def runs() -> tuple[np.ndarray, list[np.ndarray]]:
    rng = np.random.default_rng(1)
    place = _route(2, 120)
    # noisy enough that the best match is sometimes wrong: R@K then has room to grow
    return place + 2.0 * rng.normal(size=place.shape), [place + 2.0 * rng.normal(size=place.shape)]


METHODS = {
    "global": lambda t, r: aligner.align(t, r),
    "paper": lambda t, r: aligner.align(t, r, formulation="paper", k_max=5, solver="dp", couple_references=False),
    "exact": lambda t, r: aligner.align(t, r, formulation="exact", k_max=5, solver="dp", couple_references=False),
    "velocity": lambda t, r: aligner.align(t, r, formulation="velocity"),
    "nearest": lambda t, r: run_baseline("nearest", t, r),
    "seqslam": lambda t, r: run_baseline("seqslam", t.astype(np.float32), [x.astype(np.float32) for x in r]),
    # ABLE-M takes bit-packed binary descriptors: the signs of these
    "ablem": lambda t, r: run_baseline("ablem", np.packbits(t > 0, axis=1), [np.packbits(x > 0, axis=1) for x in r]),
    "dag": lambda t, r: run_baseline("dag", t, r),
    "random": lambda t, r: run_baseline("random", len(t), [len(x) for x in r], {"k_max": None}),
    "diagonal": lambda t, r: run_baseline("diagonal", len(t), [len(x) for x in r]),
}


@pytest.mark.parametrize("name", sorted(METHODS))
def test_every_method_offers_ten_suppressed_candidates_its_best_match_first(runs, name):
    test, refs = runs
    mt = METHODS[name](test, refs)
    assert mt.ranked_ref.shape == (len(test), K)
    assert (mt.ranked_ref[:, 1:] >= 0).all()  # every rank after the first filled
    check_ranking(mt.ranked_ref, mt.ranked_frame)
    ok = mt.best_ref >= 0
    np.testing.assert_array_equal(mt.ranked_ref[ok, 0], mt.best_ref[ok])
    np.testing.assert_array_equal(mt.ranked_frame[ok, 0], mt.best_frame[ok])
    assert (mt.ranked_ref[~ok, 0] == -1).all()
    gt = GroundTruth.identity(len(test), 1, 2)
    r = recall_at_k(mt, gt, ks=tuple(range(1, K + 1)))
    assert all(r[k] <= r[k + 1] for k in range(1, K))
    alone = Matches(mt.method, mt.best_ref, mt.best_frame, mt.score, mt.local_frame, mt.local_cost)
    assert recall_at_k(alone, gt, ks=(1,))[1] == r[1]  # R@1 is the best match's


def test_the_defaults_candidates_are_frames_of_low_min_marginal(runs):
    # on this noisy route the default's R@10 finds true matches its pick misses
    test, refs = runs
    mt = aligner.align(test, refs)
    r = recall_at_k(mt, GroundTruth.identity(len(test), 1, 2), ks=(1, 10))
    assert r[10] > r[1]


@pytest.mark.parametrize("name", ["nearest", "dag", "random"])
def test_a_windowed_method_ranks_its_window_first_then_the_rest_of_the_reference(runs, name):
    test, refs = runs
    conf = {"k_max": 5}
    mt = run_baseline(name, test if name != "random" else len(test), refs if name != "random" else [len(refs[0])], conf)
    assert (mt.ranked_ref[:, 1:] >= 0).all()  # ten places, though a ±5 window holds at most four
    check_ranking(mt.ranked_ref, mt.ranked_frame)
    inside = np.abs(mt.ranked_frame - np.arange(len(test))[:, None]) <= 5
    declined = mt.ranked_ref[:, 0] < 0  # the DAG's hidden queries: rank 1 empty
    assert inside[~declined, 0].all()  # the match is the window's
    inside[declined, 0] = True  # an empty rank 1 is no place outside the window
    assert not (inside[:, 1:] & ~inside[:, :-1]).any()  # no window frame after one outside it
    # at most four suppressed places fit in 11 frames (after a declined query's empty rank 1)
    assert (~inside[~declined, 4:]).all() and (~inside[declined, 5:]).all()


def test_window_first_keeps_each_tiers_order_and_ties():
    from aligner.candidates import window_first

    a = np.array([[3.0], [1.0], [1.0], [np.inf]])
    b = np.array([[0.0], [2.0]])
    inside = [np.array([[True], [False], [True], [True]]), np.array([[False], [True]])]
    ra, rb = window_first([a, b], inside)
    # inside: a1 (1.0, tie broken by frame over ... a1 is outside), so inside: a2 1.0, b1 2.0, a0 3.0
    order = sorted([(ra[i, 0], "a", i) for i in range(4) if np.isfinite(ra[i, 0])] + [(rb[i, 0], "b", i) for i in range(2)])
    assert [(t, i) for _, t, i in order] == [("a", 2), ("b", 1), ("a", 0), ("b", 0), ("a", 1)]
    assert np.isinf(ra[3, 0])
