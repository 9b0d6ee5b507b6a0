"""Metrics on small cases whose precision, recall and AUC were computed by hand."""
from __future__ import annotations

import numpy as np
import pytest

from aligner.matches import Matches
from aligner.metrics import (
    GroundTruth,
    GroundTruthError,
    auc,
    localisation_errors,
    pr_curve,
    precision_at_full_recall,
    recall_at_full_precision,
    recall_at_k,
    summary,
)


def make(frames, scores, refs=None, n_refs=1, ranked=None, method="m"):
    frames = np.asarray(frames)
    refs = np.zeros(len(frames), dtype=int) if refs is None else np.asarray(refs)
    local_f = np.tile(frames, (n_refs, 1))
    local_c = np.tile(np.asarray(scores, float), (n_refs, 1))
    rr = rf = None
    if ranked is not None:
        rf = np.asarray(ranked)
        rr = np.zeros_like(rf)
    return Matches(method, refs, frames, np.asarray(scores, float), local_f, local_c, rr, rf)


def test_perfect_matcher():
    gt = GroundTruth.identity(4, 1, tolerance=0)
    c = pr_curve(make([0, 1, 2, 3], [0.4, 0.1, 0.3, 0.2]), gt)
    np.testing.assert_allclose(c.recall, [0, 0.25, 0.5, 0.75, 1.0])
    np.testing.assert_allclose(c.precision, [1, 1, 1, 1, 1])
    np.testing.assert_allclose(c.thresholds[1:], [0.1, 0.2, 0.3, 0.4])
    assert auc(c) == pytest.approx(1.0)
    assert precision_at_full_recall(c) == 1.0
    assert recall_at_full_precision(c) == 1.0


def test_all_wrong_matcher():
    gt = GroundTruth.identity(4, 1, tolerance=1)
    c = pr_curve(make([3, 3, 0, 0], [0.1, 0.2, 0.3, 0.4]), gt)
    np.testing.assert_allclose(c.recall, 0.0)
    np.testing.assert_allclose(c.precision, [1, 0, 0, 0, 0])
    assert auc(c) == 0.0
    assert precision_at_full_recall(c) == 0.0
    assert recall_at_full_precision(c) == 0.0


def test_mixed_matcher_known_points_and_auc():
    # correct, wrong, correct, wrong in score order; 4 queries with a true match
    gt = GroundTruth.identity(4, 1, tolerance=0)
    c = pr_curve(make([0, 3, 2, 0], [0.1, 0.2, 0.3, 0.4]), gt)
    np.testing.assert_allclose(c.precision, [1, 1, 0.5, 2 / 3, 0.5])
    np.testing.assert_allclose(c.recall, [0, 0.25, 0.25, 0.5, 0.5])
    # trapezoids: 0.25 * (1 + 1) / 2 + 0.25 * (0.5 + 2/3) / 2
    assert auc(c) == pytest.approx(0.25 + 0.25 * (0.5 + 2 / 3) / 2)
    # recall 1 is unreachable: two queries are matched wrongly -> P@100R = 0 by definition
    assert precision_at_full_recall(c) == 0.0
    assert recall_at_full_precision(c) == 0.25


def test_tolerance_counts_near_misses():
    gt = GroundTruth.identity(4, 1, tolerance=1)
    c = pr_curve(make([1, 3, 0, 0], [0.1, 0.2, 0.3, 0.4]), gt)
    # |1-0|<=1 ok, |3-1|=2 wrong, |0-2|=2 wrong, |0-3| wrong
    np.testing.assert_allclose(c.precision, [1, 1, 0.5, 1 / 3, 0.25])


def test_ties_give_one_point_whatever_the_order():
    gt = GroundTruth.identity(3, 1, tolerance=0)
    a = pr_curve(make([0, 0, 2], [0.1, 0.1, 0.2]), gt)  # tie: correct + wrong
    b = pr_curve(make([1, 1, 2], [0.1, 0.1, 0.2]), gt)  # same tie, correct one second
    for c in (a, b):
        np.testing.assert_allclose(c.thresholds[1:], [0.1, 0.2])
        np.testing.assert_allclose(c.precision, [1, 0.5, 2 / 3])
        np.testing.assert_allclose(c.recall, [0, 1 / 3, 2 / 3])
    assert auc(a) == auc(b) == pytest.approx(1 / 3 * 0.75 + 1 / 3 * (0.5 + 2 / 3) / 2)
    # all tied: a single point
    c = pr_curve(make([0, 1, 0], [0.5, 0.5, 0.5]), gt)
    np.testing.assert_allclose(c.precision, [1, 2 / 3])
    np.testing.assert_allclose(c.recall, [0, 2 / 3])


def test_queries_without_true_match_and_unmatched_queries():
    # query 2 has no true match anywhere; accepted, it can only be a false positive
    gt = GroundTruth.from_frames([[0, 1, -1, 3]], tolerance=0)
    assert gt.has_true_match().tolist() == [True, True, False, True]
    m = make([0, 1, 2, 3], [0.1, 0.2, 0.3, 0.4])
    c = pr_curve(m, gt)
    np.testing.assert_allclose(c.recall, [0, 1 / 3, 2 / 3, 2 / 3, 1.0])
    np.testing.assert_allclose(c.precision, [1, 1, 1, 2 / 3, 0.75])
    assert precision_at_full_recall(c) == 0.75
    assert recall_at_full_precision(c) == pytest.approx(2 / 3)
    # a query the method declines (-1 / inf) is never accepted: recall 1 is out of reach
    m2 = make([0, 1, 2, -1], [0.1, 0.2, 0.3, np.inf], refs=[0, 0, 0, -1])
    c2 = pr_curve(m2, gt)
    assert c2.recall.max() == pytest.approx(2 / 3)
    assert precision_at_full_recall(c2) == 0.0


def test_best_reference_selects_truth_row():
    # two references with different truth; the match is correct only in the named one
    gt = GroundTruth.from_frames([[0, 1, 2], [10, 11, 12]], tolerance=0)
    m = Matches("x", [0, 1, 1], [0, 11, 1], [0.1, 0.2, 0.3], np.zeros((2, 3)), np.zeros((2, 3)))
    assert gt.is_correct(m.best_ref, m.best_frame).tolist() == [True, True, False]


def test_recall_at_k_uses_ranked_candidates():
    gt = GroundTruth.identity(3, 1, tolerance=0)
    ranked = [[0, 5, 6], [4, 1, 7], [8, 9, 2]]
    m = make([0, 4, 8], [0.1, 0.2, 0.3], ranked=ranked)
    assert recall_at_k(m, gt, (1, 2, 3, 10)) == {1: pytest.approx(1 / 3), 2: pytest.approx(2 / 3), 3: 1.0, 10: 1.0}
    # without a ranking the best match is the only candidate
    m2 = make([0, 4, 8], [0.1, 0.2, 0.3])
    assert recall_at_k(m2, gt, (1, 5)) == {1: pytest.approx(1 / 3), 5: pytest.approx(1 / 3)}


def test_metric_truth_from_arclength_and_table_one_errors():
    ref_s = [np.arange(0, 101, 5.0)]  # a frame every 5 m
    test_s = np.array([0.0, 21.0, 50.0, 80.0])
    gt = GroundTruth.from_arclength(test_s, ref_s, tolerance_m=3.0)
    assert gt.true_frame.tolist() == [[0, 4, 10, 16]]
    # matches at s = 0, 30, 50, 60: errors 0, 9, 0, 20
    m = make([0, 6, 10, 12], [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_allclose(gt.error_m(m.best_ref, m.best_frame), [0, 9, 0, 20])
    assert gt.is_correct(m.best_ref, m.best_frame).tolist() == [True, False, True, False]
    e = localisation_errors(m, gt)
    assert e["mean_error_m"] == pytest.approx(29 / 4)
    assert e["variance_m2"] == pytest.approx(np.var([0, 9, 0, 20]))
    assert e["pct_beyond_7m"] == 50.0 and e["pct_beyond_10m"] == 25.0 and e["pct_beyond_15m"] == 25.0
    s = summary(m, gt)
    assert s["auc"] == pytest.approx(auc(pr_curve(m, gt))) and s["mean_error_m"] == pytest.approx(29 / 4)


def test_metric_truth_from_positions_in_2d():
    ref = [np.array([[0.0, 0], [10, 0], [20, 0]]), np.array([[0.0, 2], [10, 2], [20, 2]])]
    gt = GroundTruth.from_positions(np.array([[0.0, 0], [11, 0]]), ref, tolerance_m=1.5)
    # ref 1 lies 2 m to the side: never within 1.5 m
    assert gt.true_match_mask().tolist() == [[True, True], [False, False]]
    assert gt.is_correct([0, 1], [0, 1]).tolist() == [True, False]
    with pytest.raises(GroundTruthError, match="metric"):
        GroundTruth.identity(2).error_m([0, 0], [0, 1])


def test_bad_input_is_named():
    gt = GroundTruth.identity(3, 1, tolerance=0)
    with pytest.raises(GroundTruthError, match="4 queries.*3"):
        pr_curve(make([0, 1, 2, 3], [0.1] * 4), gt)
    with pytest.raises(GroundTruthError, match="2 references"):
        pr_curve(make([0, 1, 2], [0.1] * 3, n_refs=2), gt)
    with pytest.raises(GroundTruthError, match="empty"):
        pr_curve(make([0, 1, 2], [0.1] * 3), GroundTruth.from_frames([[-1, -1, -1]], 2))
    with pytest.raises(GroundTruthError, match="empty"):
        GroundTruth.from_frames(np.zeros((1, 0), int), 2)
    with pytest.raises(GroundTruthError, match="tolerance"):
        GroundTruth.identity(3, 1, tolerance=-1)
    with pytest.raises(GroundTruthError, match="reference 0"):
        GroundTruth.from_arclength([0.0, 1.0], [np.zeros(0)], 1.0)


def test_subset_and_tolerance_views():
    gt = GroundTruth.from_frames([[0, 1, 2], [10, 11, 12]], tolerance=0)
    one = gt.subset([1])
    assert one.num_references == 1 and one.true_frame.tolist() == [[10, 11, 12]]
    assert one.is_correct([0, 0, 0], [10, 12, 12]).tolist() == [True, False, True]
    assert gt.with_tolerance(1).subset([1]).is_correct([0, 0, 0], [10, 12, 12]).tolist() == [True, True, True]
    with pytest.raises(GroundTruthError, match="out of range"):
        gt.subset([2])
    metric = GroundTruth.from_arclength([0.0, 10.0], [np.array([0.0, 10.0]), np.array([5.0, 9.0])], 1.5)
    assert metric.subset([1]).is_correct([0, 0], [0, 1]).tolist() == [False, True]
