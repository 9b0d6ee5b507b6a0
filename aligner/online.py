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

:func:`tracker_step` and :func:`tracker_relocalise` are the velocity agent's online
tracker compiled: the same chain for every reference of a map in one call, on state
arrays instead of :class:`ForwardChain` objects, with the same bits.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from .jit import njit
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


# -- the tracker's step compiled: every reference in one call, the same bits as the loop above
#
# The helpers below repeat numpy's and Python's own arithmetic exactly (median of an even
# count = the mean of the two middle values, numpy's pairwise sum for means, Python's
# left-to-right float sum), so a compiled step answers as the numpy / Python loop of
# :class:`placeenv.agents.tracker.LoopTracker` does, bit for bit (tests hold them to it).

MODES = ("global", "track", "checked", "relocalised")  # mode codes of the compiled tracker


@njit(cache=True, nogil=True)
def _median(x, scratch):  # pragma: no cover - compiled
    """np.median of ``x`` (1-D, no NaN); ``scratch`` at least as long."""
    n = x.shape[0]
    s = scratch[:n]
    s[:] = x
    s.sort()
    h = n // 2
    if n % 2:
        return s[h]
    return (s[h - 1] + s[h]) / 2.0


@njit(cache=True, nogil=True)
def _robust(x, scratch):  # pragma: no cover - compiled
    """:func:`robust_stats` of one row: (median, spread)."""
    med = _median(x, scratch)
    n = x.shape[0]
    dev = scratch[n : 2 * n]
    for a in range(n):
        dev[a] = abs(x[a] - med)
    mad = _median(dev, scratch) * 1.4826
    return med, max(mad, 1e-9 + 1e-6 * abs(med))


@njit(cache=True, nogil=True)
def _pairwise_sum(a, n):  # pragma: no cover - compiled
    """numpy's pairwise summation of ``a[:n]`` (what ``a.mean()`` sums with)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
        i = 8
        while i < n - (n % 8):
            r0 += a[i]
            r1 += a[i + 1]
            r2 += a[i + 2]
            r3 += a[i + 3]
            r4 += a[i + 4]
            r5 += a[i + 5]
            r6 += a[i + 6]
            r7 += a[i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise_sum(a, n2) + _pairwise_sum(a[n2:], n - n2)


@njit(cache=True, nogil=True)
def _np_mean(a):  # pragma: no cover - compiled
    return _pairwise_sum(a, a.shape[0]) / a.shape[0]


@njit(cache=True, nogil=True)
def _velocity(path, k, v_start, v_min, v_max, scratch):  # pragma: no cover - compiled
    """The tracker's velocity estimate (``LoopTracker._velocity``) of ``path[:k]``."""
    if k < 3:
        return v_start
    h = k // 2
    m = k - h
    s = scratch[:m]
    for j in range(m):
        s[j] = (path[j + h] - path[j]) / h
    s.sort()
    mid = m // 2
    med = s[mid] if m % 2 else 0.5 * (s[mid - 1] + s[mid])
    return min(max(med, v_min), v_max)


@njit(cache=True, nogil=True)
def _push(i, lo, wid, back, u, t_lo, t_wid, t_back, t_u, t_head, t_count):  # pragma: no cover - compiled
    """Append one step's (beam start, back-pointers, unary) to reference ``i``'s ring."""
    H = t_lo.shape[1]
    h = (t_head[i] + 1) % H
    t_head[i] = h
    t_count[i] = min(t_count[i] + 1, H)
    t_lo[i, h] = lo
    t_wid[i, h] = wid
    t_back[i, h, :wid] = back[:wid]
    t_u[i, h, :wid] = u[:wid]


@njit(cache=True, nogil=True)
def _read_path(i, frame, k, t_lo, t_back, t_u, t_head, frames, costs):  # pragma: no cover - compiled
    """:meth:`ForwardChain.path` of reference ``i``: its last ``k`` steps, oldest first."""
    H = t_lo.shape[1]
    r = frame
    for s in range(k):
        h = (t_head[i] - s) % H
        a = r - t_lo[i, h]
        frames[k - 1 - s] = r
        costs[k - 1 - s] = t_u[i, h, a]
        r -= t_back[i, h, a]


@njit(cache=True, nogil=True)
def _chain_step(i, u, lo, wid, v, eta, d_min, d_max, D, c_lo, c_wid, c_off, c_steps, back):  # pragma: no cover - compiled
    """:meth:`ForwardChain.step` of reference ``i``'s chain in place; ``back`` receives the
    advances. Returns the beam index of the answer (the first minimum)."""
    if c_steps[i] == 0:
        for a in range(wid):
            back[a] = 0
        D[i, :wid] = u[:wid]
    else:
        new, bk = _forward_step_jit(D[i, : c_wid[i]], c_lo[i], u[:wid], lo, v, eta, d_min, d_max)
        D[i, :wid] = new
        back[:wid] = bk
    best = np.inf
    arg = 0
    for a in range(wid):
        if D[i, a] < best:
            best = D[i, a]
            arg = a
    if np.isfinite(best):  # keep the numbers small (ForwardChain.step)
        for a in range(wid):
            D[i, a] -= best
        c_off[i] += best
    c_lo[i] = lo
    c_wid[i] = wid
    c_steps[i] += 1
    return arg


@njit(cache=True, nogil=True)
def tracker_step(sims_s: np.ndarray, S: int, bands: np.ndarray, lo: np.ndarray, wid: np.ndarray, mode: np.ndarray,
                 col_med: np.ndarray, col_mad: np.ndarray, offsets: np.ndarray, columns: bool, eta: float, d_min: int,
                 d_max: int, lost_cost: float, periodic: bool, v_start: float, v_min: float, v: np.ndarray,
                 D: np.ndarray, c_lo: np.ndarray, c_wid: np.ndarray, c_off: np.ndarray, c_steps: np.ndarray,
                 t_lo: np.ndarray, t_wid: np.ndarray, t_back: np.ndarray, t_u: np.ndarray, t_head: np.ndarray,
                 t_count: np.ndarray, frame: np.ndarray, score: np.ndarray, paths: np.ndarray, path_costs: np.ndarray,
                 path_len: np.ndarray, check: np.ndarray, scratch: np.ndarray, u_buf: np.ndarray,
                 back_buf: np.ndarray) -> int:  # pragma: no cover - compiled
    """One tracker step for every reference (``LoopTracker.step`` up to the checks).

    ``sims_s`` ``(N*S,)`` float32 similarities to the row-statistics sample, ``bands``
    ``(N, n_max)`` float32 to each reference's beam ``lo .. lo + wid``; ``mode`` 0 global,
    1 track. Fills the answer, its window score and path; ``check[i]`` marks the tracked
    references a whole-reference check must look at (their velocity is left to it).
    State, per reference ``i`` (:class:`placeenv.agents.tracker.OnlineTracker` makes it):
    the chain (:class:`ForwardChain`'s ``D`` over its beam ``c_lo, c_wid``, offset
    ``c_off``, ``c_steps``), the ring of its last ``H`` steps (``t_lo``, ``t_wid``,
    ``t_back``, ``t_u``; newest at ``t_head``, ``t_count`` held) and its velocity ``v``.
    Returns -1, or the first reference whose unary has NaN entries.
    """
    N = lo.shape[0]
    H = t_lo.shape[1]
    for i in range(N):
        med, mad = _robust(1.0 - sims_s[i * S : (i + 1) * S].astype(np.float64), scratch)
        w = wid[i]
        row0 = offsets[i] + lo[i]
        for a in range(w):
            cost = 1.0 - np.float64(bands[i, a])
            z = (cost - med) / mad
            if columns:
                z = z + (cost - col_med[row0 + a]) / col_mad[row0 + a]
            if np.isnan(z):
                return i
            u_buf[a] = z
        arg = _chain_step(i, u_buf, lo[i], w, v[i], eta, d_min, d_max, D, c_lo, c_wid, c_off, c_steps, back_buf)
        _push(i, lo[i], w, back_buf, u_buf, t_lo, t_wid, t_back, t_u, t_head, t_count)
        n = offsets[i + 1] - offsets[i]
        f = lo[i] + arg
        value = D[i, arg] + c_off[i]
        lost = not np.isfinite(value) or (arg == 0 and lo[i] > 0) or (arg == w - 1 and lo[i] + w < n)
        k = min(t_count[i], H)
        _read_path(i, f, k, t_lo, t_back, t_u, t_head, paths[i], path_costs[i])
        total = 0.0
        for s in range(k):  # Python's sum: left to right
            total += path_costs[i, s]
        if not np.isnan(lost_cost) and path_costs[i, k - 1] > lost_cost:
            lost = True
        frame[i] = f
        score[i] = total / k
        path_len[i] = k
        check[i] = mode[i] == 1 and (periodic or lost)
        if not check[i]:
            v[i] = _velocity(paths[i], k, v_start, v_min, d_max - 1.0, scratch)
    return -1


@njit(cache=True, nogil=True)
def tracker_relocalise(i: int, cost: np.ndarray, sample: np.ndarray, col_med: np.ndarray, col_mad: np.ndarray,
                       offsets: np.ndarray, columns: bool, eta: float, d_min: int, d_max: int, v_start: float,
                       v_min: float, v: np.ndarray, D: np.ndarray, c_lo: np.ndarray, c_wid: np.ndarray,
                       c_off: np.ndarray, c_steps: np.ndarray, t_lo: np.ndarray, t_wid: np.ndarray, t_back: np.ndarray,
                       t_u: np.ndarray, t_head: np.ndarray, t_count: np.ndarray, frame: np.ndarray, score: np.ndarray,
                       paths: np.ndarray, path_costs: np.ndarray, path_len: np.ndarray, scratch: np.ndarray,
                       cand_D: np.ndarray, cand_back: np.ndarray, cand_u: np.ndarray, cand_frames: np.ndarray,
                       cand_costs: np.ndarray) -> int:  # pragma: no cover - compiled
    """``LoopTracker._relocalise`` for reference ``i``, then its velocity: ``cost`` ``(k, n)``
    the buffered frames' costs over the whole reference, ``sample`` ``(k, S)`` to its
    sample. Returns 1 if the check's chain replaced the track, 0 if not, -1 on NaN."""
    k, n = cost.shape
    o = offsets[i]
    # the candidate: a chain over the whole reference from the oldest buffered frame
    prev_lo = 0
    off = 0.0
    for j in range(k):
        med, mad = _robust(sample[j], scratch)
        for a in range(n):
            z = (cost[j, a] - med) / mad
            if columns:
                z = z + (cost[j, a] - col_med[o + a]) / col_mad[o + a]
            if np.isnan(z):
                return -1
            cand_u[j, a] = z
        if j == 0:
            cand_D[:n] = cand_u[0, :n]
            cand_back[0, :n] = 0
        else:
            new, bk = _forward_step_jit(cand_D[:n], prev_lo, cand_u[j, :n], 0, v[i], eta, d_min, d_max)
            cand_D[:n] = new
            cand_back[j, :n] = bk
        best = np.inf
        for a in range(n):
            if cand_D[a] < best:
                best = cand_D[a]
        if np.isfinite(best):
            for a in range(n):
                cand_D[a] -= best
            off += best
    arg = 0
    for a in range(n):
        if cand_D[a] < cand_D[arg]:
            arg = a
    r = arg
    for j in range(k - 1, -1, -1):
        cand_frames[j] = r
        cand_costs[j] = cand_u[j, r]
        r -= cand_back[j, r]
    m = path_len[i]
    adopt = not (m >= k and _np_mean(cand_costs[:k]) >= _np_mean(path_costs[i, m - k : m]))
    if adopt:
        H = t_lo.shape[1]
        D[i, :n] = cand_D[:n]
        c_lo[i], c_wid[i], c_off[i], c_steps[i] = 0, n, off, k
        t_count[i] = 0
        t_head[i] = H - 1
        for j in range(k):
            _push(i, 0, n, cand_back[j], cand_u[j], t_lo, t_wid, t_back, t_u, t_head, t_count)
        total = 0.0
        for j in range(k):
            paths[i, j] = cand_frames[j]
            path_costs[i, j] = cand_costs[j]
            total += cand_costs[j]
        frame[i] = arg
        score[i] = total / k
        path_len[i] = k
    v[i] = _velocity(paths[i], path_len[i], v_start, v_min, d_max - 1.0, scratch)
    return 1 if adopt else 0


__all__ = ["ForwardChain", "OnlineError", "filter_chain", "forward_step", "robust_stats", "tracker_relocalise",
           "tracker_step"]
