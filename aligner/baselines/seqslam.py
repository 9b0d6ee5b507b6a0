"""SeqSLAM (Milford & Wyeth 2012) with OpenSeqSLAM's defaults (Suenderhauf et al. 2013).

Per reference, as published:

1. descriptors: 64x32 grey thumbnails with 8x8 patch normalisation (extractor ``"seqslam"``);
2. difference matrix ``D[r, j]``: mean absolute difference (SAD / pixels) between reference
   frame ``r`` and test frame ``j``;
3. local contrast enhancement: every ``D[r, j]`` is standardised by the mean and sample
   standard deviation of ``D[r-5 .. r+5, j]`` (``contrast_window = 10`` rows, clipped at the
   ends), then the matrix is shifted so that its minimum is 0;
4. sequence search: for every candidate ``(r, j)`` and velocity ``v`` in 0.8, 0.9, ..., 1.2
   the trajectory through ``(r, j)`` over the ``ds + 1 = 11`` test frames ``j - 5 .. j + 5``
   sums ``DD[r + round(v t), j + t]``; the candidate's score is the lowest sum over ``v``;
5. the match of test frame ``j`` is the candidate of lowest score, and its score is that
   sum divided by the lowest sum of the same column outside ``+-rwindow / 2 = 5`` frames of it
   (best / second best; lower is better).

Choices where OpenSeqSLAM says nothing or cannot apply here, all documented:

- trajectories are anchored *at* the candidate: OpenSeqSLAM starts them at ``r - ds/2`` and
  steps ``floor(v t)``, so for ``v != 1`` they pass beside ``(r, j)``, an off-by-one bias at
  ``v = 1.2``;
- boundary frames (the first and last ``ds/2`` test frames, which OpenSeqSLAM leaves
  unmatched) get *clipped* sequences: test frames outside the sequence are dropped from the
  sum. Reference frames outside the reference cost ``inf`` (OpenSeqSLAM's "penalise running
  out of data" row). ``sequence="lookback"`` uses the ``ds + 1`` frames ``j - ds .. j`` only
  (what an online agent can see);
- ``k_max`` restricts the *match* to ``|r - j| <= k_max``; the second best of the ratio is
  still searched over the whole reference (outside the ``rwindow`` around the match): in a
  window of 11 frames a rival outside ``+-5`` frames would not exist;
- a column with no finite rival gets ratio 1 (no evidence of distinctiveness).

The sequence search is vectorised: one shifted-array addition per (velocity, step) pair,
``(m_i, m)`` at a time; no Python loop over frames.

Candidates for recall@K (``top_k = 10``): the match, then the reference frames of lowest
ratio score of the query (its own score matrix, every reference), each more than two
frames from the earlier ones in its reference (:mod:`aligner.candidates`); with ``k_max`` the
window's frames first, then the rest of the reference.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
from scipy.spatial.distance import cdist

from ..matches import Matches
from . import BaselineError, SequenceLike, as_reference_list, describe_all, matches_from_scores, merge_conf

default_conf: dict[str, Any] = {
    "descriptor": "seqslam",
    "descriptor_conf": None,
    "size": None,
    "ds": 10,
    "v_min": 0.8,
    "v_max": 1.2,
    "v_step": 0.1,
    "contrast_window": 10,
    # False skips step 3 (an ablation: on high-frame-rate data the enhancement can hurt)
    "contrast_enhancement": True,
    "rwindow": 10,
    "sequence": "centred",  # or "lookback"
    "k_max": None,
    "top_k": 10,
}


def difference_matrix(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(m_ref, m)`` mean absolute difference between reference rows ``y`` and test rows ``x``."""
    return cdist(np.asarray(y, np.float64), np.asarray(x, np.float64), metric="cityblock") / x.shape[1]


def enhance_contrast(d: np.ndarray, window: int) -> np.ndarray:
    """OpenSeqSLAM's local contrast enhancement along the reference axis, minimum shifted to 0."""
    n = d.shape[0]
    half = window // 2
    r = np.arange(n)
    a = np.maximum(0, r - half)
    b = np.minimum(n, r + half + 1)
    cnt = (b - a)[:, None].astype(np.float64)
    zero = np.zeros((1, d.shape[1]))
    c1 = np.concatenate([zero, np.cumsum(d, axis=0)])
    c2 = np.concatenate([zero, np.cumsum(d * d, axis=0)])
    s1 = c1[b] - c1[a]
    s2 = c2[b] - c2[a]
    mean = s1 / cnt
    var = np.maximum(s2 - cnt * mean * mean, 0.0) / np.maximum(cnt - 1, 1)
    std = np.sqrt(var)
    dd = np.divide(d - mean, std, out=np.zeros_like(d), where=std > 1e-12)
    return dd - dd.min()


def velocities(conf: dict[str, Any]) -> np.ndarray:
    """The velocities searched (0.8, 0.9, ..., 1.2 by default)."""
    lo, hi, st = float(conf["v_min"]), float(conf["v_max"]), float(conf["v_step"])
    if not (0 < lo <= hi) or st <= 0:
        raise BaselineError(f"baseline 'seqslam': need 0 < v_min <= v_max and v_step > 0, got {lo}, {hi}, {st}")
    return np.round(np.arange(lo, hi + st / 2, st), 10)


def sequence_offsets(ds: int, sequence: str) -> np.ndarray:
    """Test-frame offsets ``t`` of one sequence: ``-ds/2 .. ds/2`` centred, ``-ds .. 0`` look-back."""
    if sequence == "centred":
        return np.arange(-(ds // 2), ds - ds // 2 + 1)
    if sequence == "lookback":
        return np.arange(-ds, 1)
    raise BaselineError(f"baseline 'seqslam': sequence must be 'centred' or 'lookback', got {sequence!r}")


def sequence_scores(dd: np.ndarray, t: np.ndarray, vs: np.ndarray) -> np.ndarray:
    """``(m_ref, m)``: lowest trajectory sum over ``vs`` through every ``(r, j)``.

    Test frames off the sequence's ends are dropped; reference frames off the reference cost inf.
    """
    m_ref, m = dd.shape
    # distinct trajectories only: several velocities round to the same offsets when ds is small
    offs = np.unique(np.round(vs[:, None] * t[None, :]).astype(np.int64), axis=0)
    pr = int(np.abs(offs).max())
    pc = int(np.abs(t).max())
    padded = np.full((m_ref + 2 * pr, m + 2 * pc), np.inf)
    padded[pr : pr + m_ref, pc : pc + m] = dd
    padded[:, :pc] = 0.0
    padded[:, pc + m :] = 0.0
    best = np.full((m_ref, m), np.inf)
    for row in offs:
        acc = np.zeros((m_ref, m))
        for o, dt in zip(row, t):
            acc += padded[pr + o : pr + o + m_ref, pc + dt : pc + dt + m]
        np.minimum(best, acc, out=best)
    return best


def ratio_scores(s: np.ndarray, k_max: int | None, rwindow: int) -> np.ndarray:
    """Scores divided per column by the lowest score outside ``+-rwindow/2`` of the column's best.

    The best is taken within ``|r - j| <= k_max``; the rival over the whole column.
    """
    m_ref, m = s.shape
    r = np.arange(m_ref)[:, None]
    j = np.arange(m)[None, :]
    inwin = np.ones_like(s, dtype=bool) if k_max is None else np.abs(r - j) <= k_max
    best_r = np.argmin(np.where(inwin, s, np.inf), axis=0)
    best = s[best_r, np.arange(m)]
    rival = np.where(np.abs(r - best_r[None, :]) > rwindow // 2, s, np.inf).min(axis=0)
    # no finite rival, or a zero rival: no evidence of distinctiveness -> the best gets ratio 1
    bad = ~np.isfinite(rival) | (rival <= 0)
    denom = np.where(bad, np.where(np.isfinite(best) & (best > 0), best, 1.0), rival)
    return s / denom[None, :]


def match(test: SequenceLike, references: Sequence[SequenceLike], conf: dict[str, Any] | None = None) -> Matches:
    """SeqSLAM against every reference separately; the lowest ratio over references wins."""
    conf = merge_conf(default_conf, conf, "seqslam")
    ds = int(conf["ds"])
    if ds < 1:
        raise BaselineError(f"baseline 'seqslam': ds must be >= 1, got {conf['ds']}")
    if int(conf["contrast_window"]) < 2 or int(conf["rwindow"]) < 0:
        raise BaselineError("baseline 'seqslam': contrast_window must be >= 2 and rwindow >= 0")
    vs = velocities(conf)
    t = sequence_offsets(ds, conf["sequence"])
    refs = as_reference_list(references, "seqslam")
    x, ys, t_desc = describe_all(test, refs, conf["descriptor"], conf["descriptor_conf"], conf["size"], "seqslam")
    t0 = time.perf_counter()
    scores = []
    for y in ys:
        dd = difference_matrix(x, y)
        if conf["contrast_enhancement"]:
            dd = enhance_contrast(dd, int(conf["contrast_window"]))
        s = sequence_scores(dd, t, vs)
        scores.append(ratio_scores(s, conf["k_max"], int(conf["rwindow"])))
    keys = ("ds", "v_min", "v_max", "v_step", "contrast_window", "contrast_enhancement", "rwindow", "sequence", "k_max")
    info = {k: conf[k] for k in keys}
    info["describe_seconds"] = t_desc
    out = matches_from_scores("seqslam", scores, conf["k_max"], conf["top_k"], info)
    out.info["match_seconds"] = time.perf_counter() - t0
    out.info["seconds"] = t_desc + out.info["match_seconds"]
    return out
