"""Ranked candidates per query for recall@K: the K best frames with non-maximum suppression.

VPR-Bench reports R@K, so every method offers :data:`K` candidates per query (the
``Matches.ranked_ref`` / ``ranked_frame`` arrays, ``(m, K)``, best first). A method's
candidates are the K best frames of its own score (lower is better) with suppression:
each pick lies more than :data:`TOLERANCE` frames from every earlier pick in its
reference (any frame of another reference is free), so the K candidates are K different
places rather than K neighbours of one frame. The method's best match always comes first,
bit for bit what it is without the ranking; ties go to the lower reference, then the lower
frame (the order ``argmin`` breaks them in). ``-1`` fills the ranks a query has no
candidate for (a short reference, or a window with few frames).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

#: candidates per query (VPR-Bench's largest K is 10)
K = 10
#: picks within this many frames of an earlier pick in the same reference are suppressed
#: (the default aligner's TOLERANCE: the same match within it)
TOLERANCE = 2


def suppressed_top_k(
    scores: Sequence[np.ndarray],
    first_ref: np.ndarray | None = None,
    first_frame: np.ndarray | None = None,
    k: int = K,
    tolerance: int = TOLERANCE,
) -> tuple[np.ndarray, np.ndarray]:
    """``(m, k)`` ranked references and frames from per-reference scores ``(n_i, m)``.

    ``inf`` (or NaN) marks no candidate. ``first_ref`` / ``first_frame`` (``(m,)``, -1: none)
    force the first candidate (a method whose best match is not the argmin of these scores,
    e.g. a path's state); the rest follow greedily, lowest score first, suppressed around
    every pick including the forced one. A query whose forced first is -1 (the method
    declined to match it, e.g. the DAG's hidden node) keeps rank 1 empty, so its R@1 stays
    the method's, and its other ranks are filled from the scores.
    """
    if k < 1 or tolerance < 0:
        raise ValueError(f"need k >= 1 and tolerance >= 0, got {k}, {tolerance}")
    m = scores[0].shape[1]
    stacked = np.concatenate([np.where(np.isnan(s), np.inf, np.asarray(s, dtype=np.float64)) for s in scores], axis=0)
    owner = np.concatenate([np.full(s.shape[0], i, dtype=np.int64) for i, s in enumerate(scores)])
    frame = np.concatenate([np.arange(s.shape[0], dtype=np.int64) for s in scores])
    offsets = np.cumsum([0] + [s.shape[0] for s in scores])
    cols = np.arange(m)
    ranked_ref = np.full((m, k), -1, dtype=np.int64)
    ranked_frame = np.full((m, k), -1, dtype=np.int64)
    work = stacked.copy()  # suppressed entries become inf as picks are made

    def take(c: int, ok: np.ndarray, ref: np.ndarray, fr: np.ndarray) -> None:
        ranked_ref[ok, c] = ref[ok]
        ranked_frame[ok, c] = fr[ok]
        # suppress the pick's neighbourhood in its reference (rows of that reference only)
        for d in range(-tolerance, tolerance + 1):
            f = fr + d
            inside = ok & (f >= 0) & (f < offsets[np.maximum(ref, 0) + 1] - offsets[np.maximum(ref, 0)])
            work[offsets[ref[inside]] + f[inside], cols[inside]] = np.inf

    start = 0
    if first_ref is not None:
        fr_ref = np.asarray(first_ref, dtype=np.int64)
        fr_frame = np.asarray(first_frame, dtype=np.int64)
        take(0, (fr_ref >= 0) & (fr_frame >= 0), fr_ref, fr_frame)
        start = 1
    for c in range(start, k):
        row = np.argmin(work, axis=0)  # the lowest stacked index among ties: reference, then frame
        ok = np.isfinite(work[row, cols])
        if not ok.any():
            break
        take(c, ok, owner[row], frame[row])
    return ranked_ref, ranked_frame


def window_first(scores: Sequence[np.ndarray], inside: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Scores that rank every candidate inside its window (``inside``, ``(n_i, m)`` bool)
    before every one outside it, each tier in the order of ``scores`` (ties: the lower
    reference, then frame): a windowed method's candidates after its window's places are
    the rest of the reference by its own score (a ``±5`` window holds at most four)."""
    clean = [np.where(np.isnan(x), np.inf, np.asarray(x, dtype=np.float64)) for x in scores]
    stacked = np.concatenate(clean, axis=0)
    n = stacked.shape[0]
    rank = np.empty_like(stacked)
    order = np.argsort(stacked, axis=0, kind="stable")
    np.put_along_axis(rank, order, np.arange(n, dtype=np.float64)[:, None].repeat(stacked.shape[1], 1), axis=0)
    rank = np.where(np.isfinite(stacked), rank + np.where(np.concatenate(inside, axis=0), 0.0, float(n)), np.inf)
    return np.split(rank, np.cumsum([x.shape[0] for x in clean])[:-1], axis=0)


def check_ranking(ranked_ref: np.ndarray, ranked_frame: np.ndarray, tolerance: int = TOLERANCE) -> None:
    """Raise ``AssertionError`` unless the picks of every query are > ``tolerance`` apart
    within a reference and the filled ranks come before the unfilled ones, rank 1 aside
    (a declined query's), for tests."""
    for rr, rf in zip(np.asarray(ranked_ref), np.asarray(ranked_frame)):
        filled = rr >= 0
        assert not (filled[2:] & ~filled[1:-1]).any(), f"a gap in the ranking {rr.tolist()}"
        for a in range(len(rr)):
            for b in range(a + 1, len(rr)):
                if filled[a] and filled[b] and rr[a] == rr[b]:
                    assert abs(int(rf[a]) - int(rf[b])) > tolerance, f"{rr.tolist()} {rf.tolist()} not suppressed"


__all__ = ["K", "TOLERANCE", "suppressed_top_k", "check_ranking"]


def band_then_reference(
    test_desc: np.ndarray,
    ref_descs: Sequence[np.ndarray],
    best_ref: np.ndarray,
    best_frame: np.ndarray,
    centre: np.ndarray | None,
    half_width: int,
    k: int = K,
) -> tuple[np.ndarray, np.ndarray]:
    """Candidates of a method that searches a band: its best match, then the frames of
    lowest ``1 - cos`` (eq. 1) inside the band (``|frame - centre[i, j]| <= half_width``;
    ``centre`` ``(N, m)``, ``None``: the diagonal), then the rest of the reference by the
    same cost, so a narrow band (the paper's ``±5`` holds at most four suppressed picks)
    still offers ``k`` places. Memory: one ``(n_i, m)`` cost matrix per reference.
    """
    from .windows import unit_rows

    m = len(test_desc)
    # float32 products (as the velocity chain's): ranks after the first need no more, and
    # float64 copies of long descriptors (the paper's HOG) cost seconds on 200 frames
    test_u = unit_rows(test_desc)
    scores = []
    for i, ref in enumerate(ref_descs):
        c = 1.0 - (unit_rows(ref) @ test_u.T).astype(np.float64)  # (n_i, m), in [0, 2]; a zero row costs 1
        mid = np.arange(m)[None, :] if centre is None else np.asarray(centre)[i][None, :]
        inside = np.abs(np.arange(len(ref))[:, None] - mid) <= int(half_width)
        # every band frame (cost <= 2) ranks before every frame outside it (cost >= 3)
        scores.append(np.where(inside, c, c + 3.0))
    return suppressed_top_k(scores, best_ref, best_frame, k)


__all__ += ["band_then_reference", "window_first"]
