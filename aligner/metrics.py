"""The field's metrics for place recognition: ground truth, PR curves, AUC, recall@K, errors.

Definitions (VPR_Tutorial's, used everywhere in this project):

- every query (test frame ``j``) has one best match ``(best_ref[j], best_frame[j])`` and a
  ``score`` (lower is better); at threshold ``t`` the query is *accepted* when
  ``score <= t``. A query with ``best_ref < 0`` or a non-finite score is never accepted;
- an accepted query is a true positive (TP) when its match is correct under the ground
  truth, else a false positive (FP) -- also when the query has no true match at all;
- precision ``P = TP / (TP + FP)`` over the accepted queries, recall
  ``R = TP / (number of queries that have a true match)``;
- the PR curve has one point per *distinct* score (tied queries enter together, so ties
  never produce an order-dependent staircase), preceded by the anchor point
  ``(R = 0, P = 1)`` at threshold ``-inf`` (nothing accepted), as VPR_Tutorial does, so
  that a perfect matcher has AUC 1;
- ``auc``: trapezoid rule over that curve in recall order;
- ``precision_at_full_recall`` (P@100R, the paper's headline): the best precision among
  the points whose recall is 1; **0 when 100 % recall is unreachable** (some query with a
  true match is never matched correctly, e.g. its best match is wrong);
- ``recall_at_full_precision`` (R@100P): the largest recall among the non-anchor points
  whose precision is 1; 0 when the most confident query is already wrong.

The paper's own P@100R (section V-A) differs: there a wrongly matched query is a false
positive and only a *rejected* query a false negative, so accepting every query reaches
100 % recall and the precision there is the share of correct matches among the matched
queries (:func:`paper_precision_at_full_recall`, ``p_at_100r_paper`` in :func:`summary`).
When every query is matched and has a true match it equals recall@1. That is the
informative number; VPR_Tutorial's P@100R is 0 after the first wrong best match.

The ground truth itself (:class:`GroundTruth`: frame, sets and metric kinds, and when a
match is correct) lives in :mod:`aligner.groundtruth` and is re-exported here.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from .groundtruth import GroundTruth, GroundTruthError
from .matches import Matches

#: the paper's Table I error thresholds, metres
ERROR_THRESHOLDS_M = (7.0, 10.0, 15.0)

#: the one name of every figure, in every command's output (``compare``'s table, ``align``'s
#: and ``run-agent``'s summaries): two different P@100R exist, so neither is ever bare
METRIC_LABELS = {
    "auc": "AUC",
    "p_at_100r": "P@100R (VPR_Tutorial)",
    "p_at_100r_paper": "P@100R (paper)",
    "r_at_100p": "R@100P",
    "recall@1": "R@1",
    "recall@5": "R@5",
    "recall@10": "R@10",
}
#: one line per label: what it means (the footnote of ``compare``'s table, the README)
METRIC_DEFINITIONS = {
    "auc": "AUC: area under the PR curve (threshold swept over the match scores; VPR_Tutorial's).",
    "p_at_100r": "P@100R (VPR_Tutorial): best precision at recall 1, where a wrong best match is a miss; "
                 "0 unless every query with a true match is matched correctly.",
    "p_at_100r_paper": "P@100R (paper): precision with every matched query accepted (the paper's section V-A: "
                       "only a rejected query is a miss); equals R@1 when every query is matched and has a true match.",
    "r_at_100p": "R@100P: largest recall at precision 1.",
    "recall@K": "R@K: share of queries with a true match that have a correct match among their K best candidates.",
}


@dataclass(frozen=True)
class PRCurve:
    """A precision-recall curve; index 0 is the anchor ``(R=0, P=1)`` at threshold ``-inf``."""

    precision: np.ndarray
    recall: np.ndarray
    thresholds: np.ndarray

    def __len__(self) -> int:
        return len(self.thresholds)


def _validate(matches: Matches, gt: GroundTruth) -> np.ndarray:
    if matches.num_queries != gt.num_queries:
        raise GroundTruthError(
            f"method {matches.method!r} gives {matches.num_queries} queries but the ground truth has {gt.num_queries}"
        )
    if matches.num_references != gt.num_references:
        raise GroundTruthError(
            f"method {matches.method!r} matched {matches.num_references} references but the ground truth "
            f"has {gt.num_references}"
        )
    positives = gt.has_true_match()
    if not positives.any():
        raise GroundTruthError(
            f"ground truth is empty: none of its {gt.num_queries} queries has a true match "
            f"(tolerance {gt.tolerance} {'m' if gt.is_metric else 'frames'}), so recall is undefined"
        )
    return positives


def accepted_mask(matches: Matches) -> np.ndarray:
    """Queries that some finite threshold accepts (a match and a finite score)."""
    return (matches.best_ref >= 0) & (matches.best_frame >= 0) & np.isfinite(matches.score)


def pr_curve(matches: Matches, gt: GroundTruth) -> PRCurve:
    """Precision and recall at every distinct score (see the module docstring)."""
    positives = _validate(matches, gt)
    correct = gt.is_correct(matches.best_ref, matches.best_frame)
    ok = accepted_mask(matches)
    score = matches.score[ok]
    corr = correct[ok]
    order = np.argsort(score, kind="stable")
    score, corr = score[order], corr[order]
    tp = np.cumsum(corr)
    n_acc = np.arange(1, len(score) + 1)
    # the last index of every run of equal scores: tied queries are accepted together
    last = np.flatnonzero(np.r_[score[1:] != score[:-1], True]) if len(score) else np.zeros(0, dtype=int)
    tp, n_acc, thr = tp[last], n_acc[last], score[last]
    precision = np.r_[1.0, tp / n_acc]
    recall = np.r_[0.0, tp / positives.sum()]
    return PRCurve(precision.astype(np.float64), recall.astype(np.float64), np.r_[-np.inf, thr])


def auc(curve: PRCurve) -> float:
    """Area under the PR curve, trapezoid rule in recall order (the anchor included)."""
    return float(np.trapezoid(curve.precision, curve.recall))


def precision_at_full_recall(curve: PRCurve) -> float:
    """Best precision at recall 1 (P@100R); 0 when recall 1 is never reached."""
    full = curve.recall >= 1.0 - 1e-12
    return float(curve.precision[full].max()) if full.any() else 0.0


def recall_at_full_precision(curve: PRCurve) -> float:
    """Largest recall with precision 1 (R@100P), anchor excluded; 0 if the first accepted query is wrong."""
    perfect = curve.precision[1:] >= 1.0 - 1e-12
    return float(curve.recall[1:][perfect].max()) if perfect.any() else 0.0


def paper_precision_at_full_recall(matches: Matches, gt: GroundTruth) -> float:
    """The paper's P@100R: with every query accepted, the share of correct matches among them.

    Section V-A counts a wrong match as FP and only a rejected query as FN, so accepting
    every matched query is 100 % recall; unmatched queries (no candidate, infinite score)
    are never accepted. 0 when nothing is matched.
    """
    _validate(matches, gt)
    accepted = accepted_mask(matches)
    n = int(accepted.sum())
    return float((gt.is_correct(matches.best_ref, matches.best_frame) & accepted).sum() / n) if n else 0.0


def recall_at_k(matches: Matches, gt: GroundTruth, ks: Sequence[int] = (1, 5, 10)) -> dict[int, float]:
    """Fraction of queries with a true match that have a correct match among the top ``K``.

    Uses ``matches.ranked_ref/ranked_frame`` (best first); without them the best match is
    the only candidate. A method offering fewer than ``K`` candidates gets no credit for
    the missing ones (its R@K is its R@width). The threshold plays no part here.
    """
    positives = _validate(matches, gt)
    if any(int(k) < 1 for k in ks):
        raise ValueError(f"recall@K needs K >= 1, got {list(ks)}")
    if matches.ranked_ref is not None:
        rr, rf = matches.ranked_ref, matches.ranked_frame
    else:
        rr, rf = matches.best_ref[:, None], matches.best_frame[:, None]
    hit = np.stack([gt.is_correct(rr[:, c], rf[:, c]) for c in range(rr.shape[1])], axis=1)
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), np.iinfo(np.int64).max)
    n = positives.sum()
    return {int(k): float(((first < int(k)) & positives).sum() / n) for k in ks}


def localisation_errors(
    matches: Matches, gt: GroundTruth, thresholds_m: Sequence[float] = ERROR_THRESHOLDS_M
) -> dict[str, Any]:
    """The paper's Table I figures over every query's best match (no threshold on the score).

    ``mean_error_m`` and ``variance_m2`` (population variance) are over the queries that got a
    match; ``pct_beyond_<T>m`` is the percentage of *all* queries whose error exceeds ``T`` m,
    an unmatched query counting as beyond every threshold.
    """
    if matches.num_queries != gt.num_queries:
        raise GroundTruthError(
            f"method {matches.method!r} gives {matches.num_queries} queries but the ground truth has {gt.num_queries}"
        )
    err = gt.error_m(matches.best_ref, matches.best_frame)
    fin = np.isfinite(err)
    out: dict[str, Any] = {
        "mean_error_m": float(err[fin].mean()) if fin.any() else float("nan"),
        "variance_m2": float(err[fin].var()) if fin.any() else float("nan"),
        "unmatched": int((~fin).sum()),
    }
    for t in thresholds_m:
        out[f"pct_beyond_{t:g}m"] = float(100.0 * (err > t).sum() / len(err))
    return out


def summary(matches: Matches, gt: GroundTruth, ks: Sequence[int] = (1, 5, 10)) -> dict[str, Any]:
    """Every figure for one method, JSON-friendly (floats and ints only)."""
    curve = pr_curve(matches, gt)
    out: dict[str, Any] = {
        "method": matches.method,
        "queries": int(matches.num_queries),
        "with_true_match": int(gt.has_true_match().sum()),
        "auc": auc(curve),
        "p_at_100r": precision_at_full_recall(curve),
        "p_at_100r_paper": paper_precision_at_full_recall(matches, gt),
        "r_at_100p": recall_at_full_precision(curve),
    }
    for k, v in recall_at_k(matches, gt, ks).items():
        out[f"recall@{k}"] = v
    if gt.is_metric:
        out.update(localisation_errors(matches, gt))
    return out


__all__ = [
    "ERROR_THRESHOLDS_M",
    "METRIC_LABELS",
    "METRIC_DEFINITIONS",
    "GroundTruth",
    "GroundTruthError",
    "PRCurve",
    "accepted_mask",
    "pr_curve",
    "auc",
    "precision_at_full_recall",
    "paper_precision_at_full_recall",
    "recall_at_full_precision",
    "recall_at_k",
    "localisation_errors",
    "summary",
]
