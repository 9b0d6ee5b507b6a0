"""From a min cut to the matching surface and the global best matches (section IV-D).

Per column ``(i, j)``: every cut shift edge ``a -> a+1`` makes its two endpoints
candidates (see :mod:`aligner.network` for why both); the match is the candidate of
lowest cost, ``k* = a* - k_max``, i.e. reference frame ``j + k*``. A match whose frame
falls outside reference ``i`` is no match (frame -1, cost inf). Per test frame ``j``
the global best match is the reference of lowest local cost, and that cost is the
score eq. (8) thresholds. Ties go to the lower level / lower reference index.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np


@dataclass(frozen=True)
class Surface:
    """The matching surface of one cut.

    Attributes:
        shift: ``(N, m)`` int, chosen ``k*`` per column.
        local_frame: ``(N, m)`` int, ``j + k*``, -1 outside the reference.
        local_cost: ``(N, m)`` float, cost of the chosen node, inf outside.
        cuts_per_column: ``(N, m)`` int, number of cut shift edges (1 unless the paper
            graph cut the column more than once).
        best_ref, best_frame, score: ``(m,)``, the global best match per test frame.
        ranked_ref, ranked_frame: ``(m, N)``, all local matches best first.
    """

    shift: np.ndarray
    local_frame: np.ndarray
    local_cost: np.ndarray
    cuts_per_column: np.ndarray
    best_ref: np.ndarray
    best_frame: np.ndarray
    score: np.ndarray
    ranked_ref: np.ndarray
    ranked_frame: np.ndarray


def read_surface(cost: np.ndarray, source_side: np.ndarray, ref_lengths: Sequence[int] | None = None) -> Surface:
    """The matching surface of the cut ``source_side`` of a ``(N, m, K)`` cost volume.

    Args:
        cost: the cost volume (``C[i, j, k + k_max]``).
        source_side: ``(N, m, K)`` bool, the source side of a finite cut (level 0 on
            the source side, level K-1 on the sink side in every column).
        ref_lengths: frames per reference (default: ``m`` each).
    """
    cost = np.asarray(cost, dtype=np.float64)
    S = np.asarray(source_side, dtype=bool)
    if S.shape != cost.shape:
        raise ValueError(f"source_side {S.shape} does not match the cost volume {cost.shape}")
    N, m, K = cost.shape
    if not S[..., 0].all() or S[..., -1].any():
        raise ValueError("source_side is not a finite cut: level 0 must be on the source side, level K-1 on the sink side")
    lengths = np.full(N, m, dtype=np.int64) if ref_lengths is None else np.asarray(list(ref_lengths), dtype=np.int64)
    if lengths.shape != (N,) or (lengths < 1).any():
        raise ValueError(f"ref_lengths must be {N} positive lengths, got {list(lengths)}")
    cut = S[..., :-1] & ~S[..., 1:]
    candidate = np.zeros_like(S)
    candidate[..., :-1] |= cut
    candidate[..., 1:] |= cut
    level = np.argmin(np.where(candidate, cost, np.inf), axis=-1)
    return surface_from_levels(cost, level, lengths, cut.sum(axis=-1))


def surface_from_levels(
    cost: np.ndarray, level: np.ndarray, ref_lengths: Sequence[int], cuts_per_column: np.ndarray | None = None
) -> Surface:
    """The surface for a chosen level per column (``(N, m)`` ints in ``[0, K)``)."""
    N, m, K = cost.shape
    lengths = np.asarray(list(ref_lengths), dtype=np.int64)
    shift = np.asarray(level, dtype=np.int64) - (K - 1) // 2
    frame = np.arange(m)[None, :] + shift
    inside = (frame >= 0) & (frame < lengths[:, None])
    chosen = np.take_along_axis(cost, (shift + (K - 1) // 2)[..., None], axis=-1)[..., 0]
    local_cost = np.where(inside, chosen, np.inf)
    local_frame = np.where(inside, frame, -1)

    order = np.argsort(local_cost.T, axis=1, kind="stable")  # (m, N), best first
    ranked_cost = np.take_along_axis(local_cost.T, order, axis=1)
    ranked_frame = np.take_along_axis(local_frame.T, order, axis=1)
    ranked_ref = np.where(np.isfinite(ranked_cost), order, -1)
    return Surface(
        shift=shift,
        local_frame=local_frame,
        local_cost=local_cost,
        cuts_per_column=np.zeros((N, m), dtype=np.int64) if cuts_per_column is None else cuts_per_column,
        best_ref=ranked_ref[:, 0].copy(),
        best_frame=ranked_frame[:, 0].copy(),
        score=ranked_cost[:, 0],
        ranked_ref=ranked_ref,
        ranked_frame=ranked_frame,
    )
