"""The experiments' figures of one run: the project's summary plus the paper's own metrics."""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np

from aligner.matches import Matches
# the paper's P@100R (section V-A: a wrong match is an FP, only a rejected query an FN) is
# aligner.metrics' own; re-exported here, where the experiments have always read it
from aligner.metrics import (ERROR_THRESHOLDS_M, GroundTruth, accepted_mask, localisation_errors,
                             paper_precision_at_full_recall, summary)  # noqa: F401

from .matchers import local_oracle
from .setups import Setup


def paper_pr_curve(matches: Matches, gt: GroundTruth) -> tuple[np.ndarray, np.ndarray]:
    """The paper's PR curve: ``(precision, recall)`` at every distinct score, anchor ``(R=0, P=1)`` first.

    ``R = TP / (TP + FN)`` where FN counts the *rejected* queries that have a true match
    (section V-A), so accepting everything reaches ``R = 1`` at ``P`` = the fraction of
    correct matches (:func:`paper_precision_at_full_recall`).
    """
    ok = accepted_mask(matches)
    correct = gt.is_correct(matches.best_ref, matches.best_frame) & ok
    positive = gt.has_true_match()
    order = np.argsort(np.where(ok, matches.score, np.inf), kind="stable")
    order = order[ok[order]]
    score = matches.score[order]
    tp = np.cumsum(correct[order])
    n_acc = np.arange(1, len(order) + 1)
    acc_pos = np.cumsum(positive[order])  # accepted queries that have a true match
    last = np.flatnonzero(np.r_[score[1:] != score[:-1], True]) if len(score) else np.zeros(0, dtype=int)
    tp, n_acc, acc_pos = tp[last], n_acc[last], acc_pos[last]
    fn = positive.sum() - acc_pos
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = np.where(tp + fn > 0, tp / (tp + fn), 0.0)
    return np.r_[1.0, tp / n_acc], np.r_[0.0, recall]


def paper_auc(matches: Matches, gt: GroundTruth) -> float:
    """Area under :func:`paper_pr_curve` (trapezoid rule in recall order)."""
    p, r = paper_pr_curve(matches, gt)
    order = np.argsort(r, kind="stable")
    return float(np.trapezoid(p[order], r[order]))


def scaled_thresholds(setup: Setup, paper_metres_per_frame: float = 1.0) -> tuple[float, ...]:
    """The paper's Table I thresholds (7/10/15 m at IIIT-H's ~1 m per frame) scaled to a route.

    IIIT-H at 10 fps moves ~1 m per frame; our routes are shorter and sampled more coarsely,
    so the thresholds keep their size in *frames*: ``T * (our metres per frame) / 1 m``.
    """
    f = setup.metres_per_frame / paper_metres_per_frame if math.isfinite(setup.metres_per_frame) else 1.0
    return tuple(round(t * f, 2) for t in ERROR_THRESHOLDS_M)


def evaluate(matches: Matches, gt: GroundTruth, *, error_thresholds_m: Sequence[float] = ERROR_THRESHOLDS_M) -> dict[str, Any]:
    """Every figure of one run: AUC, both P@100R, R@100P, R@1/5/10 and (metric truth) Table I errors."""
    s = summary(matches, gt)
    row: dict[str, Any] = {
        "auc": s["auc"],
        "auc_paper": paper_auc(matches, gt),
        "p100r_paper": s["p_at_100r_paper"],
        "p100r": s["p_at_100r"],
        "r100p": s["r_at_100p"],
        "r1": s["recall@1"],
        "r5": s["recall@5"],
    }
    if gt.num_references > 1:
        row["local_oracle"] = local_oracle(matches, gt)
    if gt.is_metric:
        e = localisation_errors(matches, gt, tuple(error_thresholds_m))
        row["mean_err_m"] = e["mean_error_m"]
        row["var_err_m2"] = e["variance_m2"]
        for k, t in enumerate(error_thresholds_m):
            row[f"pct_gt_T{k + 1}"] = e[f"pct_beyond_{t:g}m"]
    return row
