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
running minima (a distance transform): O(K) per column, O(m K) in all (compiled with
numba in :mod:`aligner.kernels`, which keeps the numpy loop as its bit-identical twin).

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
the dual grid, compiled likewise) to the exact min-cut value.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import kernels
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
            face left of column ``j`` at label ``a`` (``gaps[0] = 0``), where the
            certificate fails (the relaxation sweeps start from them); None when certified.
    """

    value: float
    labels: np.ndarray
    certified: bool
    gaps: np.ndarray | None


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
    # Reductions instead of elementwise masks: no (m, K) temporaries (NaN fails every test).
    if not (shift.min() >= 0 and shift.max() < np.inf):
        raise DPError("shift capacities must be finite and >= 0")
    if occ.size == 0:
        return shift, occ, False
    lo, hi = occ.min(), occ.max()
    if not lo >= 0:
        raise DPError("occlusion capacities must be >= 0 (inf allowed)")
    infinite = bool(hi == np.inf)
    if infinite and lo != np.inf:
        raise DPError("occlusion capacities must be all finite or all infinite (eta = inf)")
    return shift, occ, infinite


def _coords(occ: np.ndarray, n: int, infinite: bool) -> np.ndarray:
    """W[j, a] = sum_{l=1..a} occ[j, l] for labels a in [0, n-1] (levels 0, K-1 never cut)."""
    return kernels.chain_coords_numpy(occ, n, infinite)


def chain_dp(shift: np.ndarray, occ: np.ndarray, formulation: str = "paper") -> ChainSolution:
    """Best prefix labelling of one chain (N = 1), by dynamic programming over j.

    Args:
        shift: ``(m, K-1)``, capacity of shift edge ``a -> a+1`` of column ``j``.
        occ: ``(m-1, K)``, capacity of the occlusion edge at level ``l`` between columns
            ``j`` and ``j+1`` (all ``inf`` for eta = inf).
        formulation: "paper" (one-sided pairwise cost) or "exact" (two-sided).
    """
    shift, occ, infinite = _check(shift, occ, formulation)
    # The loop over columns runs compiled (aligner.kernels; its numpy twin without numba).
    gaps, labels, value, certified = kernels.chain_dp(shift, occ, infinite, formulation == "exact")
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
    target, converged = kernels.chain_sweeps(sol.gaps.copy(), shift, occ, infinite, sol.value, max_sweeps)
    if converged:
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
