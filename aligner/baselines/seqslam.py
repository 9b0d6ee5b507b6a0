"""SeqSLAM (Milford & Wyeth 2012) at OpenSeqSLAM's parameters and steps (Suenderhauf et al. 2013).

:data:`confs` names the configurations, merged like hloc's: ``"openseqslam"`` (the default,
OpenSeqSLAM's ``defaultParameters.m`` and ``doFindMatches.m``) and ``"project-previous"``
(this module's default before it was checked against OpenSeqSLAM's code, kept to reproduce
older tables). ``match(test, refs, confs["project-previous"])`` runs a named one; any key
may be overridden on top.

The ``"openseqslam"`` steps, per reference:

1. preprocessing (extractor ``"seqslam"``, :mod:`aligner.descriptors.thumbnail`): grey
   64x32 thumbnails, every 8x8 patch stored as ``127 + round(z)`` (``normalization.mode = 1``);
2. difference matrix ``D[r, j]``: sum of absolute differences between reference frame ``r``
   and test frame ``j`` (divided by the pixel count; a constant scale that no later step sees);
3. local contrast enhancement (``contrastEnhancement.R = 10``): every ``D[r, j]`` standardised
   by the mean and sample standard deviation of ``D[r-5 .. r+5, j]`` (clipped at the ends),
   then the whole matrix shifted so that its minimum is 0;
4. trajectory search (``matching.ds = 10``, ``vmin = 0.8``, ``vmax = 1.2``): for the test
   frames ``j - ds/2 .. j + ds/2`` and every start ``s`` in the reference the trajectory
   visits reference ``s + floor(v t)``, ``t = 0 .. ds``, for ``v`` in ``moves / ds`` with
   ``moves = vmin*ds, vmin*ds + 1, ..., <= vmax*ds`` (OpenSeqSLAM ignores ``vskip``; at
   ``ds = 10`` this is 0.8, 0.9, ..., 1.2). A trajectory leaving the reference costs inf
   (its "penalise running out of data" row). The score of ``s`` is its lowest sum over ``v``
   and the match is reported at ``s + ds/2`` (the trajectory's middle at ``v = 1``); an odd
   ``ds`` is made even (``ds + mod(ds, 2)``), as OpenSeqSLAM does;
5. the first and last ``ds/2`` test frames are left unmatched (``best_frame = -1``);
6. the match's score is the lowest sum divided by the lowest sum outside
   ``+-Rwindow/2 = 5`` start frames of it (``Rwindow = 10``; lower is better).

Where this module departs from OpenSeqSLAM, and why:

- the patch normalisation stores a flat patch (standard deviation 0) as 127; OpenSeqSLAM
  computes ``127 + NaN``, which MATLAB's uint8 cast makes 0, so a flat patch (saturated
  sky, black borders) differs by 127 per pixel from any textured one: an accident of the
  cast, not a parameter (the thumbnail extractor's choice). On Nordland 1.6% of the summer
  patches are flat and OpenSeqSLAM's 0 costs 0.17 of accuracy (0.828 -> 0.655);
- thumbnails are shrunk with OpenCV's ``INTER_AREA``, not MATLAB's anti-aliased
  ``imresize(..., 'lanczos3')``, and greyed by OpenCV's weights (0.299, 0.587, 0.114, as
  ``rgb2gray``'s to 4 digits): the extractor's documented deviation. On the 64x32 Nordland
  frames no resize happens;
- OpenSeqSLAM divides the SAD by the number of reference frames (``sum(abs(d))/n``, a slip):
  here by the pixel count. Both are constants that the contrast enhancement and the ratio
  cancel; they change only the raw matrix's scale when the enhancement is switched off;
- a flat contrast window (standard deviation 0) gives 0, not MATLAB's ``NaN``/``inf``;
- several references: each is matched separately and the lowest ratio wins (OpenSeqSLAM
  takes one); ``k_max`` restricts the match to ``|r - j| <= k_max`` (the project's window;
  ``None``, OpenSeqSLAM's whole reference, by default); the rival of the ratio is still
  searched over the whole reference;
- a start ``s`` whose middle ``s + ds/2`` lies past the reference's end is no candidate
  (OpenSeqSLAM would report a frame that does not exist; this happens only for
  ``v_min < 0.5``, where some trajectory from ``s`` can stay inside the reference);
- a column with no finite rival gets ratio 1 (no evidence of distinctiveness), a zero
  rival likewise; ``matching.Rrecent`` is read by no OpenSeqSLAM step and is absent here.

``"project-previous"`` differs from ``"openseqslam"`` in three steps: trajectories anchored
*at* the candidate (``r + round(v t)``, ``t = -ds/2 .. ds/2``, so every velocity passes
through ``(r, j)``); *clipped* sequences at the ends instead of unmatched frames (test
frames off the sequence's ends are dropped from the sum, so every frame is answered); and
velocities ``v_min, v_min + v_step, ..., v_max``. ``sequence="lookback"`` uses the
``ds + 1`` frames ``j - ds .. j`` only (what an online agent can see, :mod:`placeenv`).

OpenSeqSLAM's report at ``s + ds/2`` is kept although it is biased for ``v != 1``: the best
trajectory meets test frame ``j`` at ``s + floor(v ds/2)``. At ds = 10, v <= 1.2 that is at
most one frame; at ds = 30, v = 1.4 six, which is why the centred layout is kept as a named
configuration rather than dropped.

Measured against TimQuelch/seqslam (a public C++ SeqSLAM with its own ``config.json``) on
the first half of the Nordland line, winter against summer, within +-2 frames
(docs/results/seqslam/, ``scripts/compare_seqslam.py``): this module at ``"openseqslam"``
0.828, the C++ at OpenSeqSLAM's parameters 0.782, the C++ at its own config 0.926, and
``"project-previous"`` at the C++'s sequence length and velocities (ds 30, v 0.9-1.6) 0.956.
The C++ is not OpenSeqSLAM: CLAHE on the images instead of patch normalisation, a 10-row
contrast window, sequences of 30 frames at 0.9-1.6, and the raw sequence score instead of
the ratio; its higher number is its longer sequence.

The sequence search is vectorised: one shifted-array addition per (trajectory, step) pair,
``(m_i, m)`` at a time; no Python loop over frames.

Candidates for recall@K (``top_k = 10``, the project's, not OpenSeqSLAM's): the match, then
the reference frames of lowest ratio score of the query (its own score matrix, every
reference), each more than two frames from the earlier ones in its reference
(:mod:`aligner.candidates`); with ``k_max`` the window's frames first, then the rest of the
reference. An unmatched end frame has no first candidate; the later ones come from its
clipped sequence.
"""
from __future__ import annotations

import time
from typing import Any, Sequence

import numpy as np
from scipy.spatial.distance import cdist

from ..matches import Matches
from . import BaselineError, SequenceLike, as_reference_list, describe_all, matches_from_scores, merge_conf

#: the trajectory layouts: OpenSeqSLAM's (start at ``s``, ``floor(v t)``), and the project's
SEQUENCES = ("openseqslam", "centred", "lookback")
#: what happens to test frames whose sequence would run off the test's ends
ENDS = ("unmatched", "clipped")

_COMMON: dict[str, Any] = {
    "descriptor": "seqslam",
    "descriptor_conf": None,
    "size": None,
    "ds": 10,
    "v_min": 0.8,
    "v_max": 1.2,
    "contrast_window": 10,
    # False skips step 3 (an ablation: on high-frame-rate data the enhancement can hurt)
    "contrast_enhancement": True,
    "rwindow": 10,
    "k_max": None,
    "top_k": 10,
}

#: named configurations (see the module docstring)
confs: dict[str, dict[str, Any]] = {
    # defaultParameters.m: ds 10, vmin 0.8, vmax 1.2 (vskip unused: steps of 1/ds),
    # contrastEnhancement.R 10, Rwindow 10; doFindMatches.m's trajectories and ends
    "openseqslam": {**_COMMON, "v_step": None, "sequence": "openseqslam", "ends": "unmatched"},
    # this module's default until it was checked against OpenSeqSLAM's code
    "project-previous": {**_COMMON, "v_step": 0.1, "sequence": "centred", "ends": "clipped"},
}
DEFAULT_CONF = "openseqslam"
default_conf: dict[str, Any] = confs[DEFAULT_CONF]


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


def even_ds(ds: int, sequence: str) -> int:
    """The sequence length used: OpenSeqSLAM makes ``ds`` even (``ds + mod(ds, 2)``)."""
    return ds + ds % 2 if sequence == "openseqslam" else ds


def velocities(conf: dict[str, Any]) -> np.ndarray:
    """The velocities searched (0.8, 0.9, ..., 1.2 by default).

    ``v_step=None`` is OpenSeqSLAM's grid: ``moves / ds`` for ``moves = v_min*ds, v_min*ds + 1,
    ... <= v_max*ds`` (every distinct trajectory end, whatever ``vskip`` says).
    """
    lo, hi, st = float(conf["v_min"]), float(conf["v_max"]), conf.get("v_step")
    if not (0 < lo <= hi):
        raise BaselineError(f"baseline 'seqslam': need 0 < v_min <= v_max, got v_min={lo}, v_max={hi}")
    if st is None:
        ds = even_ds(int(conf["ds"]), str(conf.get("sequence", "openseqslam")))
        # MATLAB's colon move_min:move_max, then v = move / ds, as doFindMatches.m computes them
        moves = lo * ds + np.arange(int(np.floor(hi * ds - lo * ds + 1e-9)) + 1)
        return moves / ds
    st = float(st)
    if st <= 0:
        raise BaselineError(f"baseline 'seqslam': v_step must be > 0 or None (OpenSeqSLAM's 1/ds), got {st}")
    return np.round(np.arange(lo, hi + st / 2, st), 10)


def sequence_offsets(ds: int, sequence: str) -> np.ndarray:
    """Test-frame offsets ``t`` of one sequence: ``-ds/2 .. ds/2`` (OpenSeqSLAM's and centred,
    ``ds`` made even for OpenSeqSLAM's), ``-ds .. 0`` look-back."""
    if sequence in ("openseqslam", "centred"):
        ds = even_ds(ds, sequence)
        return np.arange(-(ds // 2), ds - ds // 2 + 1)
    if sequence == "lookback":
        return np.arange(-ds, 1)
    raise BaselineError(f"baseline 'seqslam': sequence must be one of {SEQUENCES}, got {sequence!r}")


def trajectory_offsets(t: np.ndarray, vs: np.ndarray, sequence: str = "centred") -> np.ndarray:
    """``(trajectories, len(t))`` reference offsets from the candidate ``r``, one row per distinct
    trajectory.

    OpenSeqSLAM's: the trajectory starts at ``s = r - ds/2`` and visits ``s + floor(v (t + ds/2))``
    (so for ``v != 1`` it passes beside ``(r, j)``); centred and look-back: ``r + round(v t)``.
    """
    t = np.asarray(t)
    if sequence == "openseqslam":
        half = -int(t[0])
        steps = np.floor(vs[:, None] * (t[None, :] + half)).astype(np.int64)
        offs = steps - half
    else:
        offs = np.round(vs[:, None] * t[None, :]).astype(np.int64)
    # distinct trajectories only: several velocities give the same offsets when ds is small
    return np.unique(offs, axis=0)


def sequence_scores(
    dd: np.ndarray, t: np.ndarray, vs: np.ndarray, offsets: np.ndarray | None = None, ends: str = "clipped"
) -> np.ndarray:
    """``(m_ref, m)``: lowest trajectory sum over ``vs`` for every candidate ``(r, j)``.

    ``offsets`` (default: the centred ``round(v t)``, :func:`trajectory_offsets`) are the
    trajectories' reference offsets from ``r``. Reference frames off the reference cost inf;
    test frames off the test's ends are dropped (``ends="clipped"``), or the whole column is
    inf (``ends="unmatched"``, OpenSeqSLAM's: no match for those frames).
    """
    if ends not in ENDS:
        raise BaselineError(f"baseline 'seqslam': ends must be one of {ENDS}, got {ends!r}")
    m_ref, m = dd.shape
    offs = trajectory_offsets(t, vs) if offsets is None else np.asarray(offsets, np.int64)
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
    if ends == "unmatched":
        j = np.arange(m)
        best[:, (j + t.min() < 0) | (j + t.max() >= m)] = np.inf
    return best


def ratio_scores(s: np.ndarray, k_max: int | None, rwindow: int) -> np.ndarray:
    """Scores divided per column by the lowest score outside ``+-rwindow/2`` of the column's best.

    The best is taken within ``|r - j| <= k_max``; the rival over the whole column. A column
    with no finite score (an unmatched frame) stays inf.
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


def check_conf(conf: dict[str, Any]) -> None:
    """Refuse a bad configuration before any work; the error names the option."""
    def integer(key: str, low: int) -> int:
        v = conf[key]
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise BaselineError(f"baseline 'seqslam': {key} must be an integer >= {low}, got {v!r}")
        return int(v)

    integer("ds", 1)
    integer("contrast_window", 2)
    integer("rwindow", 0)
    if conf["sequence"] not in SEQUENCES:
        raise BaselineError(f"baseline 'seqslam': sequence must be one of {SEQUENCES}, got {conf['sequence']!r}")
    if conf["ends"] not in ENDS:
        raise BaselineError(f"baseline 'seqslam': ends must be one of {ENDS}, got {conf['ends']!r}")
    velocities(conf)


def conf_name(conf: dict[str, Any]) -> str:
    """The name of the configuration ``conf`` equals, or ``"custom"``."""
    return next((name for name, c in confs.items() if c == conf), "custom")


def declined_frames(m: int, t: np.ndarray, ends: str) -> np.ndarray:
    """``(m,)`` bool: the test frames left unmatched (OpenSeqSLAM's ends: the sequence runs off)."""
    j = np.arange(m)
    if ends == "clipped":
        return np.zeros(m, dtype=bool)
    return (j + t.min() < 0) | (j + t.max() >= m)


def score_matrix(x: np.ndarray, y: np.ndarray, conf: dict[str, Any]) -> dict[str, np.ndarray]:
    """One reference's steps 2-6 on descriptors: ``D``, enhanced ``DD``, sequence sums ``S`` and
    ratios (inf in the columns of unmatched frames), and ``rank``: the ratios of clipped
    sequences in those columns (equal elsewhere), to rank candidates of a declined frame."""
    d = difference_matrix(x, y)
    dd = enhance_contrast(d, int(conf["contrast_window"])) if conf["contrast_enhancement"] else d
    t = sequence_offsets(int(conf["ds"]), conf["sequence"])
    offs = trajectory_offsets(t, velocities(conf), conf["sequence"])
    clipped = sequence_scores(dd, t, None, offs, "clipped")
    # a column's ratio is its own: where no sequence was clipped the two agree exactly
    rank = ratio_scores(clipped, conf["k_max"], int(conf["rwindow"]))
    declined = declined_frames(x.shape[0], t, conf["ends"])
    s, ratio = clipped.copy(), rank.copy()
    s[:, declined] = np.inf
    ratio[:, declined] = np.inf
    return {"D": d, "DD": dd, "S": s, "ratio": ratio, "rank": rank, "declined": declined}


def withhold(out: Matches, declined: np.ndarray) -> Matches:
    """No match for the ``declined`` test frames; their ranked candidates after the first stay."""
    out.best_ref[declined] = -1
    out.best_frame[declined] = -1
    out.score[declined] = np.inf
    out.local_frame[:, declined] = -1
    out.local_cost[:, declined] = np.inf
    if out.ranked_ref is not None:
        out.ranked_ref[declined, 0] = -1
        out.ranked_frame[declined, 0] = -1
    return out


def match(test: SequenceLike, references: Sequence[SequenceLike], conf: dict[str, Any] | None = None) -> Matches:
    """SeqSLAM against every reference separately; the lowest ratio over references wins."""
    conf = merge_conf(default_conf, conf, "seqslam")
    check_conf(conf)
    refs = as_reference_list(references, "seqslam")
    x, ys, t_desc = describe_all(test, refs, conf["descriptor"], conf["descriptor_conf"], conf["size"], "seqslam")
    t0 = time.perf_counter()
    mats = [score_matrix(x, y, conf) for y in ys]
    keys = ("ds", "v_min", "v_max", "v_step", "contrast_window", "contrast_enhancement", "rwindow", "sequence",
            "ends", "k_max")
    info: dict[str, Any] = {k: conf[k] for k in keys}
    info["conf"] = conf_name(conf)
    info["ds_used"] = even_ds(int(conf["ds"]), conf["sequence"])
    info["velocities"] = [float(v) for v in velocities(conf)]
    info["describe_seconds"] = t_desc
    # candidates ranked on every frame (recall@K), then OpenSeqSLAM's unmatched ends declined
    out = matches_from_scores("seqslam", [mt["rank"] for mt in mats], conf["k_max"], conf["top_k"], info)
    withhold(out, mats[0]["declined"])
    out.info["match_seconds"] = time.perf_counter() - t0
    out.info["seconds"] = t_desc + out.info["match_seconds"]
    return out
