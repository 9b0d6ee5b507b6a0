"""N = 1: the min cut of the flow network as a dynamic program over k along j.

With one reference the network is a 2D grid (j across, level a up) with the source
under it and the sink over it. A *prefix* cut gives every column ``j`` a label
``L_j`` in ``[0, K-2]`` (source side ``{0..L_j}``, shift edge ``L_j -> L_j+1`` cut), and
its capacity is a chain energy (see :mod:`aligner.network`)::

    E(L) = sum_j sh[j, L_j] + sum_j P_j(L_j, L_{j+1})
    P_j(a, b) = W_j[a] - W_j[b]   if b < a      (a drop along +j: paid in both graphs)
              = W_j[b] - W_j[a]   if b > a      (a rise: paid only in the exact graph)
    W_j[a]    = sum_{l=1..a} occ[j, l]          (occlusion capacities between columns j, j+1)

so the pairwise cost is a one-dimensional L1 distance (exact) or its one-sided version
(paper) in the coordinates ``W_j``, and ``min_a D[a] + P(a, b)`` for all ``b`` is two
running minima (a distance transform): O(K) numpy per column, O(m K) in all.

Exactness. The exact graph's cuts are all prefix cuts, so the DP optimum *is* its min
cut. The paper's graph also has non-prefix cuts (a column cut twice). By planar duality
(the grid is planar with s and t on the outer face) its min cut is the shortest path in
the dual grid from the left face to the right face, the DP's "gap distances" ``G`` being
exactly that path's distances when it only moves rightwards; a column cut twice is a
path that steps back leftwards across a column (free in the paper graph: the shift
edge it crosses goes from the sink side to the source side). So the DP is optimal iff
no leftward step shortens anything: ``G[g] <= G[g+1]`` for all interior gaps — one
vectorised comparison (:func:`chain_dp` checks it). Where it fails,
:func:`chain_min_cut_value` runs backward/forward relaxation sweeps (Bellman-Ford on
the dual grid, numpy per column) to the exact min-cut value.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .network import FORMULATIONS


class DPError(ValueError):
    """Inputs the chain DP cannot take; the message names them."""


@dataclass(frozen=True)
class ChainSolution:
    """The best prefix labelling of one chain.

    Attributes:
        value: its energy (= the min-cut capacity when ``certified``).
        labels: ``(m,)`` int, cut shift edge per column, in ``[0, K-2]``.
        certified: the labelling is a min cut of the graph (always for "exact"; for
            "paper" when no leftward dual step can shorten the path).
        gaps: ``(m, K-1)`` dual distances: ``gaps[j, a]`` = cheapest prefix path to the
            face left of column ``j`` at label ``a`` (``gaps[0] = 0``).
    """

    value: float
    labels: np.ndarray
    certified: bool
    gaps: np.ndarray


def _check(shift: np.ndarray, occ: np.ndarray, formulation: str) -> tuple[np.ndarray, np.ndarray, bool]:
    if formulation not in FORMULATIONS:
        raise DPError(f"unknown formulation {formulation!r}; choose from {', '.join(FORMULATIONS)}")
    shift = np.asarray(shift, dtype=np.float64)
    occ = np.asarray(occ, dtype=np.float64)
    if shift.ndim != 2 or shift.shape[0] == 0 or shift.shape[1] == 0:
        raise DPError(f"shift capacities must be (m, K-1) with m, K-1 >= 1, got {shift.shape}")
    m, n = shift.shape
    if occ.shape != (m - 1, n + 1):
        raise DPError(f"occlusion capacities must be (m-1, K) = ({m - 1}, {n + 1}), got {occ.shape}")
    if not np.isfinite(shift).all() or (shift < 0).any():
        raise DPError("shift capacities must be finite and >= 0")
    if np.isnan(occ).any() or (occ < 0).any():
        raise DPError("occlusion capacities must be >= 0 (inf allowed)")
    inf = np.isinf(occ)
    if inf.any() and not inf.all():
        raise DPError("occlusion capacities must be all finite or all infinite (eta = inf)")
    return shift, occ, bool(inf.any())


def _coords(occ: np.ndarray, n: int, infinite: bool) -> np.ndarray:
    """W[j, a] = sum_{l=1..a} occ[j, l] for labels a in [0, n-1] (levels 0, K-1 never cut)."""
    W = np.zeros((occ.shape[0], n))
    if not infinite and n > 1:
        W[:, 1:] = np.cumsum(occ[:, 1:n], axis=1)
    return W


def _relax(x: np.ndarray, W: np.ndarray | None, exact: bool) -> np.ndarray:
    """min_a x[a] + P(a, b) for every b (the vertical moves inside one gap of the dual)."""
    if W is None:  # eta = inf: no move across an occlusion edge is affordable
        return x.copy() if exact else np.minimum.accumulate(x)
    down = np.minimum.accumulate((x + W)[::-1])[::-1] - W  # from a >= b: pay W[a] - W[b]
    if exact:
        up = np.minimum.accumulate(x - W) + W  # from a <= b: pay W[b] - W[a]
    else:
        up = np.minimum.accumulate(x)  # the paper's graph: a rise is free
    return np.minimum(up, down)


def _pair_cost(W: np.ndarray | None, b: int, n: int, exact: bool) -> np.ndarray:
    """P(a, b) for all a."""
    a = np.arange(n)
    if W is None:
        ok = (a == b) if exact else (a <= b)
        return np.where(ok, 0.0, np.inf)
    d = W - W[b]
    return np.abs(d) if exact else np.maximum(d, 0.0)


def chain_dp(shift: np.ndarray, occ: np.ndarray, formulation: str = "paper") -> ChainSolution:
    """Best prefix labelling of one chain (N = 1), by dynamic programming over j.

    Args:
        shift: ``(m, K-1)``, capacity of shift edge ``a -> a+1`` of column ``j``.
        occ: ``(m-1, K)``, capacity of the occlusion edge at level ``l`` between columns
            ``j`` and ``j+1`` (all ``inf`` for eta = inf).
        formulation: "paper" (one-sided pairwise cost) or "exact" (two-sided).
    """
    shift, occ, infinite = _check(shift, occ, formulation)
    exact = formulation == "exact"
    m, n = shift.shape
    W = _coords(occ, n, infinite)
    gaps = np.zeros((m, n))
    for j in range(m - 1):
        gaps[j + 1] = _relax(gaps[j] + shift[j], None if infinite else W[j], exact)
    last = gaps[-1] + shift[-1]
    labels = np.empty(m, dtype=np.int64)
    labels[-1] = int(np.argmin(last))
    value = float(last[labels[-1]])
    for j in range(m - 2, -1, -1):
        pair = _pair_cost(None if infinite else W[j], int(labels[j + 1]), n, exact)
        labels[j] = int(np.argmin(gaps[j] + shift[j] + pair))
    # A leftward dual step is free in the paper graph; if none can lower any gap
    # distance, the forward distances are shortest-path distances (Bellman-Ford's
    # optimality condition) and the prefix labelling is a min cut.
    certified = exact or bool(np.all(gaps[1:-1] <= gaps[2:]))
    return ChainSolution(value, labels, certified, gaps)


def chain_min_cut_value(
    shift: np.ndarray,
    occ: np.ndarray,
    formulation: str = "paper",
    max_sweeps: int = 10_000,
    solution: ChainSolution | None = None,
) -> float:
    """The exact min-cut capacity of a chain's graph, non-prefix cuts included.

    For "exact" this is the DP optimum. For "paper" it is the shortest path in the dual
    grid where a step leftwards across a column is free: relaxation sweeps (backward,
    then forward) from the DP's distances until nothing changes. ``solution``: the
    :func:`chain_dp` result of the same chain, if already computed.
    """
    sol = solution if solution is not None else chain_dp(shift, occ, formulation)
    if sol.certified:
        return sol.value
    shift, occ, infinite = _check(shift, occ, formulation)
    m, n = shift.shape
    W = None if infinite else _coords(occ, n, infinite)
    gaps = sol.gaps.copy()
    target = sol.value

    def improve(g: int, cand: np.ndarray) -> bool:
        better = cand < gaps[g] - 1e-12 * (1.0 + np.abs(gaps[g]))
        if better.any():
            gaps[g] = np.minimum(gaps[g], cand)
            return True
        return False

    for _ in range(max_sweeps):
        changed = False
        for g in range(m - 2, 0, -1):  # leftward across column g: gap g+1 -> gap g, free
            changed |= improve(g, _relax(gaps[g + 1], None if W is None else W[g - 1], False))
        for g in range(1, m):  # rightward across column g-1, paying its shift edge
            changed |= improve(g, _relax(gaps[g - 1] + shift[g - 1], None if W is None else W[g - 1], False))
        target = min(target, float(np.min(gaps[-1] + shift[-1])))
        if not changed:
            return target
    raise RuntimeError(f"chain_min_cut_value: no fixpoint after {max_sweeps} sweeps")


def chain_energy(labels: np.ndarray, shift: np.ndarray, occ: np.ndarray, formulation: str = "paper") -> float:
    """Energy (cut capacity) of a prefix labelling of one chain, by the formula."""
    shift, occ, infinite = _check(shift, occ, formulation)
    m, n = shift.shape
    labels = np.asarray(labels, dtype=np.int64)
    if labels.shape != (m,) or labels.min() < 0 or labels.max() > n - 1:
        raise DPError(f"labels must be ({m},) in [0, {n - 1}]")
    unary = float(shift[np.arange(m), labels].sum())
    if m == 1:
        return unary
    a, b = labels[:-1], labels[1:]
    if infinite:
        bad = (a != b) if formulation == "exact" else (b < a)
        return float("inf") if bad.any() else unary
    W = _coords(occ, n, infinite)
    d = W[np.arange(m - 1), a] - W[np.arange(m - 1), b]
    pair = np.abs(d) if formulation == "exact" else np.maximum(d, 0.0)
    return unary + float(pair.sum())


def chain_terms(cost: np.ndarray, eta: float) -> tuple[np.ndarray, np.ndarray]:
    """Shift ``(m, K-1)`` and occlusion ``(m-1, K)`` capacities of a ``(m, K)`` cost chain."""
    c = np.asarray(cost, dtype=np.float64)
    shift = (c[:, :-1] + c[:, 1:]) / 2.0
    occ = np.full((c.shape[0] - 1, c.shape[1]), np.inf) if np.isinf(eta) else eta * (c[:-1] + c[1:]) / 2.0
    return shift, occ
