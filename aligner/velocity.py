"""The velocity-aware formulation: smooth the reference frame's *advance*, not the shift.

The paper's prior (and the exact graph's) penalises changes of the shift ``k`` between
consecutive test frames. ``k`` is constant only when test and reference move at the
same speed; at double speed it drifts by one per frame and every step is penalised. Here
the label of test frame ``j`` on reference ``i`` is the matched reference frame ``r_j``
(node ``(j, a)`` of a band, ``r_j = c_j + a - w``, see :mod:`aligner.windows`), and the
pairwise term between consecutive test frames is a convex function of its advance
``d_j = r_{j+1} - r_j`` relative to an expected velocity ``v_j``::

    E(r) = sum_j u[j, r_j] + eta * sum_j |d_j - v_j|,     d_min <= d_j <= d_max

with hard bounds for impossible motion (by default monotone forward progress,
``0 <= d_j <= d_max``; a reference driven the other way is handled by reversing it,
see :func:`aligner.align.align`). ``|d - v|`` with a fractional ``v`` is convex and
piecewise linear with kinks at ``floor(v)`` and ``ceil(v)``. Convex pairwise terms on
label differences are solved exactly by one min cut (Ishikawa 2003;
:mod:`aligner.velocity_network` builds that graph — the ``exact`` formulation is the
special case ``v = 1``, no bounds, on the diagonal band), and on a chain (one reference,
or references aligned independently) exactly by the dynamic program here:
``O(m K (d_max - d_min + 1))``, batched over chains.

Costs are normalised first (:func:`normalise`): each reference's band costs become
robust z-scores (median and MAD over the band), so ``eta`` is in units of "spreads of
this reference's costs" — the same meaning for any descriptor and any dataset — and the
global pick compares references on one scale.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: default lower bound on the advance (monotone forward progress)
D_MIN = 0
#: the normalised cost of a node outside the reference (far above any real match)
OUTSIDE_Z = 10.0


class VelocityError(ValueError):
    """Inputs the velocity formulation cannot take; the message names them."""


@dataclass(frozen=True)
class ChainResult:
    """Optimal labelling of a batch of chains.

    Attributes:
        labels: ``(B, m)`` int, the level ``a`` of every test frame.
        value: ``(B,)`` float, the optimal energy of every chain.
    """

    labels: np.ndarray
    value: np.ndarray


def median(c: np.ndarray, axis: int = 0) -> np.ndarray:
    """``np.median(c, axis)`` for arrays without NaN, to the bit: the middle order statistic,
    or the two middle ones' ``(lo + hi) / 2`` (np.median's mean of two). np.median's NaN
    check imports numpy.ma (~20 ms of a command's start)."""
    n = c.shape[axis]
    if n == 0:
        return np.median(c, axis=axis)  # NaN, and numpy's warning
    part = np.partition(c, sorted({(n - 1) // 2, n // 2}), axis=axis)
    lo = np.take(part, (n - 1) // 2, axis=axis)
    return lo if n % 2 else (lo + np.take(part, n // 2, axis=axis)) / 2


def normalise(cost: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """Robust z-scores of one reference's band costs: ``(c - median) / (1.4826 MAD)``.

    Statistics over the nodes ``inside`` the reference only; outside nodes get
    :data:`OUTSIDE_Z`. The result is shifted by nothing: callers that need
    non-negative capacities subtract the minimum (which changes no optimum).
    """
    c = np.asarray(cost, dtype=np.float64)
    vals = c[inside]
    if vals.size == 0:
        return np.full(c.shape, OUTSIDE_Z)
    med = float(median(vals, 0))
    mad = float(median(np.abs(vals - med), 0)) * 1.4826
    spread = max(mad, 1e-9 + 1e-6 * abs(med))
    z = (c - med) / spread
    return np.where(inside, np.minimum(z, OUTSIDE_Z), OUTSIDE_Z)


def expected_velocity(centre: np.ndarray, window: int) -> np.ndarray:
    """``(m-1,)`` expected advance per test step: the band centre's slope over ``+-window``."""
    c = np.asarray(centre, dtype=np.float64)
    m = len(c)
    if m < 2:
        return np.zeros(0)
    j = np.arange(m - 1) + 0.5
    lo = np.clip(np.floor(j - window).astype(np.int64), 0, m - 1)
    hi = np.clip(np.ceil(j + window).astype(np.int64), 0, m - 1)
    return (c[hi] - c[lo]) / np.maximum(hi - lo, 1)


def _check_chain(unary: np.ndarray, centre: np.ndarray, v: np.ndarray, eta: np.ndarray, d_min: int, d_max: int):
    u = np.asarray(unary, dtype=np.float64)
    if u.ndim == 2:
        u = u[None]
    if u.ndim != 3 or 0 in u.shape:
        raise VelocityError(f"unary must be (B, m, K) or (m, K) and non-empty, got shape {np.shape(unary)}")
    B, m, K = u.shape
    c = np.broadcast_to(np.asarray(centre, dtype=np.int64), (B, m))
    vv = np.broadcast_to(np.asarray(v, dtype=np.float64), (B, max(m - 1, 0)))
    e = np.broadcast_to(np.asarray(eta, dtype=np.float64), (B,))
    if np.isnan(u).any():
        raise VelocityError("unary has NaN entries")
    if not np.isfinite(e).all() or (e < 0).any():
        raise VelocityError(f"eta must be finite and >= 0, got {e}")
    if not np.isfinite(vv).all():
        raise VelocityError("expected velocity has non-finite entries")
    if int(d_min) > int(d_max):
        raise VelocityError(f"d_min {d_min} > d_max {d_max}")
    return u, c, vv, e, int(d_min), int(d_max)


def load_kernel() -> None:
    """Load the compiled kernel of :func:`chain_dp` now: numba's import and its cached
    machine code take ~0.3 s that the first call would otherwise pay (``placematch align``
    does it on a thread while the frames are decoded). Same argument types as every call."""
    from . import jit

    with jit.compiling():
        chain_dp(np.zeros((1, 2, 1)), np.zeros(2, dtype=np.int64), np.zeros(1), 0.0, d_max=0)


def _check_finite(value: np.ndarray, d_min: int, d_max: int) -> None:
    if not np.isfinite(value).all():
        bad = int(np.flatnonzero(~np.isfinite(value))[0])
        raise VelocityError(f"chain {bad} has no labelling within the bounds {d_min}..{d_max} (band too narrow?)")


def chain_dp(
    unary: np.ndarray,
    centre: np.ndarray,
    v: np.ndarray,
    eta: float | np.ndarray,
    d_max: int,
    d_min: int = D_MIN,
) -> ChainResult:
    """Exact minimiser of the chain energy (module docstring), batched over chains.

    Args:
        unary: ``(B, m, K)`` (or ``(m, K)``) cost of level ``a`` at test frame ``j``.
        centre: ``(m,)`` or ``(B, m)`` band centres (reference frame of level ``w``,
            ``K = 2 w + 1``); only their differences matter.
        v: ``(m-1,)`` or ``(B, m-1)`` expected advance between test frames ``j, j+1``.
        eta: weight of ``|d - v|`` (one per chain or shared).
        d_max, d_min: hard bounds on the advance ``d``.

    Ties go to the smaller advance, then the lower level.
    """
    u, c, vv, e, d_min, d_max = _check_chain(unary, centre, v, eta, d_min, d_max)
    B, m, K = u.shape
    ds = np.arange(d_min, d_max + 1)
    # penalties of every advance at every step: (B, m-1, nd)
    pen = e[:, None, None] * np.abs(ds[None, None, :] - vv[:, :, None])
    if bool((c == c[:1]).all()):
        # One centre for the whole batch (the common case): forward and backtrack in one
        # call, compiled or its numpy twin (aligner.jit chooses; the same bits either way).
        from .kernels import velocity_chain

        labels, value = velocity_chain(u, np.diff(c[0]), ds, pen)
        _check_finite(value, d_min, d_max)
        return ChainResult(labels=labels, value=value)
    D = u[:, 0].copy()
    back = np.zeros((B, m, K), dtype=np.int16)
    levels = np.arange(K)
    rows = np.arange(B)[:, None, None]
    for j in range(m - 1):
        delta = (c[:, j + 1] - c[:, j])[:, None, None]
        prev = levels[None, None, :] + delta - ds[None, :, None]  # (B, nd, K) predecessor level
        ok = (prev >= 0) & (prev < K)
        cnd = np.where(ok, D[rows, np.clip(prev, 0, K - 1)], np.inf) + pen[:, j, :, None]
        k = np.argmin(cnd, axis=1)  # (B, K); ties: the smallest advance
        D = np.take_along_axis(cnd, k[:, None, :], axis=1)[:, 0] + u[:, j + 1]
        back[:, j + 1] = ds[k]
    labels = np.empty((B, m), dtype=np.int64)
    labels[:, -1] = np.argmin(D, axis=1)
    value = D[np.arange(B), labels[:, -1]]
    _check_finite(value, d_min, d_max)
    for j in range(m - 1, 0, -1):
        d = back[np.arange(B), j, labels[:, j]]
        labels[:, j - 1] = labels[:, j] + (c[:, j] - c[:, j - 1]) - d
    return ChainResult(labels=labels, value=value)


def chain_energy(
    labels: np.ndarray,
    unary: np.ndarray,
    centre: np.ndarray,
    v: np.ndarray,
    eta: float,
    d_max: int,
    d_min: int = D_MIN,
) -> float:
    """Energy of one labelling ``(m,)`` of one chain, by the formula (inf if out of bounds)."""
    u = np.asarray(unary, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    m, K = u.shape
    if labels.shape != (m,) or labels.min() < 0 or labels.max() >= K:
        raise VelocityError(f"labels must be ({m},) in [0, {K - 1}]")
    c = np.asarray(centre, dtype=np.int64)
    r = c + labels
    d = np.diff(r)
    if ((d < d_min) | (d > d_max)).any():
        return float("inf")
    return float(u[np.arange(m), labels].sum() + eta * np.abs(d - np.asarray(v, dtype=np.float64)).sum())


__all__ = [
    "ChainResult", "VelocityError", "chain_dp", "chain_energy", "expected_velocity", "normalise",
    "D_MIN", "OUTSIDE_Z",
]
