"""The velocity-prior chain solved online: a forward (Viterbi) DP carried from frame to frame.

:func:`aligner.velocity.chain_dp` minimises, for one reference, the chain energy

    E(r) = sum_j u[j, r_j] + eta * sum_j |d_j - v_j|,     d_min <= d_j <= d_max

over the whole test sequence at once. Online the test arrives one frame at a time and
the question is where the *newest* frame is. The forward values

    D_0(r) = u[0, r],   D_j(r) = u[j, r] + min_{d_min <= d <= d_max} D_{j-1}(r - d) + eta |d - v_j|

are the cheapest energy of a chain that ends at reference frame ``r`` on frame ``j``,
so ``argmin_r D_j`` is the last label of the offline optimum of frames ``0..j`` (the
filtering answer) and each step costs ``O(beam x (d_max - d_min + 1))``. Ties go as in
``chain_dp``: the smaller advance, then the lower frame.

:class:`ForwardChain` keeps ``D`` over a *beam* of consecutive reference frames (the
whole reference when localising, a band around the estimate while tracking; frames
outside the beam count as unreachable) and the last ``history`` steps' back-pointers,
so the recent Viterbi path — the path that ends at the filtering answer — can be read
back (:meth:`ForwardChain.path`) for a velocity estimate and a sequence score.
``D`` is stored minus its minimum (an offset kept aside), so long runs never overflow
and :attr:`ForwardChain.value` is still the chain's optimal energy.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from .kernels import njit
from .velocity import D_MIN


class OnlineError(ValueError):
    """Inputs the online chain cannot take; the message names them."""


@njit(cache=True, nogil=True)
def _forward_step_jit(prev, prev_lo, u, lo, v, eta, d_min, d_max):  # pragma: no cover - compiled
    n_new = u.shape[0]
    n_prev = prev.shape[0]
    out = np.empty(n_new)
    back = np.zeros(n_new, dtype=np.int16)
    for a in range(n_new):
        r = lo + a
        best = np.inf
        bd = d_min
        for d in range(d_min, d_max + 1):
            p = r - d - prev_lo
            if p < 0 or p >= n_prev:
                continue
            # the same sum order as chain_dp: (D + penalty) + unary
            c = prev[p] + eta * abs(d - v)
            if c < best:
                best = c
                bd = d
        out[a] = best + u[a]
        back[a] = bd
    return out, back


def forward_step(prev: np.ndarray, prev_lo: int, unary: np.ndarray, lo: int, v: float, eta: float,
                 d_max: int, d_min: int = D_MIN) -> tuple[np.ndarray, np.ndarray]:
    """One step of the forward DP (module docstring) between two beams.

    Args:
        prev: forward values of the previous frame over reference frames
            ``prev_lo .. prev_lo + len(prev) - 1`` (inf: unreachable).
        prev_lo: first reference frame of ``prev``.
        unary: ``(n,)`` costs of the new frame over reference frames ``lo .. lo + n - 1``.
        lo: first reference frame of the new beam.
        v: expected advance (reference frames per test frame) of this step.
        eta: weight of ``|d - v|``.
        d_max, d_min: hard bounds on the advance.

    Returns:
        ``(D, back)``: ``(n,)`` forward values (inf where no predecessor in the previous
        beam is within the bounds) and ``(n,)`` int16 the advance chosen into each frame.
    """
    return _forward_step_jit(np.ascontiguousarray(prev, dtype=np.float64), int(prev_lo),
                             np.ascontiguousarray(unary, dtype=np.float64), int(lo), float(v), float(eta),
                             int(d_min), int(d_max))


class ForwardChain:
    """The forward DP of one reference, carried from test frame to test frame.

    Args:
        n: frames of the reference.
        eta: weight of the velocity prior (>= 0, finite).
        d_max, d_min: bounds on the advance per test frame (``d_min <= d_max``).
        history: steps of back-pointers kept (the longest :meth:`path` readable).
    """

    def __init__(self, n: int, eta: float, d_max: int, d_min: int = D_MIN, history: int = 10) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise OnlineError(f"reference length must be a positive integer, got {n!r}")
        if not np.isfinite(eta) or eta < 0:
            raise OnlineError(f"eta must be finite and >= 0, got {eta!r}")
        if int(d_min) > int(d_max):
            raise OnlineError(f"d_min {d_min} > d_max {d_max}")
        if not isinstance(history, int) or history < 1:
            raise OnlineError(f"history must be a positive integer, got {history!r}")
        self.n, self.eta, self.d_max, self.d_min = int(n), float(eta), int(d_max), int(d_min)
        self.history = history
        self.restart()

    def restart(self) -> None:
        """Forget everything: the next frame starts a chain anywhere (free start)."""
        self.D: np.ndarray | None = None  # forward values minus self.offset over the beam
        self.lo = 0
        self.offset = 0.0
        self.steps = 0
        self._trail: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=self.history)  # (lo, back, unary) per step

    @property
    def started(self) -> bool:
        return self.D is not None

    @property
    def frame(self) -> int:
        """The filtering answer: the reference frame where the cheapest chain ends now."""
        assert self.D is not None, "no frame yet"
        return self.lo + int(np.argmin(self.D))

    @property
    def value(self) -> float:
        """The optimal chain energy of every frame so far (inf if no chain fits the bounds)."""
        assert self.D is not None, "no frame yet"
        return float(self.D.min()) + self.offset

    def step(self, unary: np.ndarray, lo: int, v: float) -> None:
        """Take the next test frame's costs ``unary`` over reference frames ``lo ..``."""
        u = np.asarray(unary, dtype=np.float64)
        if u.ndim != 1 or len(u) == 0 or lo < 0 or lo + len(u) > self.n:
            raise OnlineError(f"unary must be a non-empty 1-D beam inside the reference's {self.n} frames, "
                              f"got shape {u.shape} at frame {lo}")
        if np.isnan(u).any():
            raise OnlineError("unary has NaN entries")
        if self.D is None:
            D, back = u.copy(), np.zeros(len(u), dtype=np.int16)
        else:
            if not np.isfinite(v):
                raise OnlineError(f"expected velocity must be finite, got {v!r}")
            D, back = forward_step(self.D, self.lo, u, lo, v, self.eta, self.d_max, self.d_min)
        best = float(D.min())
        if np.isfinite(best):  # keep the numbers small; argmins and differences are unchanged
            D -= best
            self.offset += best
        self.D, self.lo = D, int(lo)
        self.steps += 1
        self._trail.append((self.lo, back, u))

    def path(self, length: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The Viterbi path's last ``length`` frames (default all kept), oldest first.

        Returns ``(frames, unary)``: the reference frame of each step of the cheapest
        chain ending at :attr:`frame`, and the unary cost it paid there.
        """
        assert self.D is not None, "no frame yet"
        k = min(len(self._trail), self.history if length is None else int(length))
        frames = np.empty(k, dtype=np.int64)
        costs = np.empty(k)
        r = self.frame
        for i in range(k):
            lo, back, u = self._trail[-1 - i]
            frames[k - 1 - i] = r
            costs[k - 1 - i] = u[r - lo]
            r -= int(back[r - lo])
        return frames, costs

    @property
    def at_edge(self) -> bool:
        """Whether the answer sits on a beam edge that is not the reference's end (the
        cheapest chain may want frames the beam did not offer)."""
        assert self.D is not None, "no frame yet"
        a = int(np.argmin(self.D))
        return (a == 0 and self.lo > 0) or (a == len(self.D) - 1 and self.lo + len(self.D) < self.n)


def filter_chain(unary: np.ndarray, v: np.ndarray | float, eta: float, d_max: int, d_min: int = D_MIN,
                 history: int | None = None) -> ForwardChain:
    """Run :class:`ForwardChain` over a whole ``(m, n)`` unary (every frame in the beam),
    keeping ``history`` steps (default all ``m``)."""
    u = np.asarray(unary, dtype=np.float64)
    if u.ndim != 2 or 0 in u.shape:
        raise OnlineError(f"unary must be (m, n) and non-empty, got shape {u.shape}")
    m, n = u.shape
    vv = np.broadcast_to(np.asarray(v, dtype=np.float64), (max(m - 1, 0),))
    chain = ForwardChain(n, eta, d_max, d_min, history=max(m, history or m))
    for j in range(m):
        chain.step(u[j], 0, float(vv[j - 1]) if j else 0.0)
    return chain


def robust_stats(sample: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Median and spread (1.4826 MAD, floored as :func:`aligner.velocity.normalise` does)
    of costs along ``axis``: a cost ``c`` becomes the robust z-score ``(c - med) / spread``."""
    s = np.asarray(sample, dtype=np.float64)
    med = np.median(s, axis=axis)
    mad = np.median(np.abs(s - np.expand_dims(med, axis)), axis=axis) * 1.4826
    return med, np.maximum(mad, 1e-9 + 1e-6 * np.abs(med))


__all__ = ["ForwardChain", "OnlineError", "filter_chain", "forward_step", "robust_stats"]
