"""Compiled inner loops (numba) of the chain dynamic programs, with numpy twins.

The DPs loop over test frames in Python; each step is a handful of numpy operations on
``(B, K)`` arrays, so for small ``K`` the interpreter, not the memory, is the bound.
The same loop compiled with numba runs at memory speed. Every kernel here has a numpy
twin that computes the same thing bit for bit (tests hold them to it), used when numba
is not installed or ``PLACEMATCH_NO_JIT=1`` is set.
"""
from __future__ import annotations

import os

import numpy as np

try:  # numba is a dependency; the fallback keeps a broken install usable and testable
    if os.environ.get("PLACEMATCH_NO_JIT"):
        raise ImportError("disabled by PLACEMATCH_NO_JIT")
    from numba import njit

    HAVE_NUMBA = True
except ImportError:  # pragma: no cover - exercised with PLACEMATCH_NO_JIT=1
    HAVE_NUMBA = False

    def njit(*args, **kwargs):  # type: ignore[no-redef]
        def wrap(f):
            return f

        return wrap if not args or not callable(args[0]) else args[0]


def velocity_forward_numpy(u: np.ndarray, delta: np.ndarray, ds: np.ndarray, pen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward pass of the velocity chain DP with one band centre for the whole batch.

    Args:
        u: ``(B, m, K)`` unary costs; delta: ``(m-1,)`` centre steps; ds: ``(nd,)`` advances
        allowed; pen: ``(B, m-1, nd)`` penalty of each advance at each step.

    Returns:
        ``(D, back)``: final ``(B, K)`` costs and ``(B, m, K)`` int16 chosen advances
        (ties: the first, i.e. smallest, advance).
    """
    B, m, K = u.shape
    D = u[:, 0].copy()
    back = np.zeros((B, m, K), dtype=np.int16)
    best = np.empty((B, K))
    cand = np.empty((B, K))
    mask = np.empty((B, K), dtype=bool)
    for j in range(m - 1):
        best.fill(np.inf)
        arg = back[:, j + 1]
        for n in range(len(ds)):
            s = int(delta[j]) - int(ds[n])  # predecessor level = level + s
            cand.fill(np.inf)
            if 0 <= s < K:
                cand[:, : K - s] = D[:, s:]
            elif -K < s < 0:
                cand[:, -s:] = D[:, : K + s]
            cand += pen[:, j, n, None]
            np.less(cand, best, out=mask)
            np.copyto(best, cand, where=mask)
            arg[mask] = ds[n]
        D = best + u[:, j + 1]
    return D, back


@njit(cache=True, nogil=True)
def _velocity_forward_jit(u, delta, ds, pen):  # pragma: no cover - compiled
    B, m, K = u.shape
    nd = ds.shape[0]
    back = np.zeros((B, m, K), dtype=np.int16)
    D = np.empty((B, K))
    nxt = np.empty((B, K))
    for b in range(B):
        for a in range(K):
            D[b, a] = u[b, 0, a]
    for j in range(m - 1):
        for b in range(B):
            for a in range(K):
                best = np.inf
                arg = 0
                for n in range(nd):
                    p = a + delta[j] - ds[n]
                    if p >= 0 and p < K:
                        c = D[b, p] + pen[b, j, n]
                        if c < best:
                            best = c
                            arg = ds[n]
                nxt[b, a] = best + u[b, j + 1, a]
                back[b, j + 1, a] = arg
        D, nxt = nxt, D
    return D, back


def velocity_forward(u: np.ndarray, delta: np.ndarray, ds: np.ndarray, pen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`velocity_forward_numpy`, compiled when numba is there (same results)."""
    if not HAVE_NUMBA:
        return velocity_forward_numpy(u, delta, ds, pen)
    return _velocity_forward_jit(
        np.ascontiguousarray(u, dtype=np.float64), np.ascontiguousarray(delta, dtype=np.int64),
        np.ascontiguousarray(ds, dtype=np.int64), np.ascontiguousarray(pen, dtype=np.float64),
    )
