"""Compiled inner loops (numba) of the chain dynamic programs, with numpy twins.

The DPs loop over test frames in Python; each step is a handful of numpy operations on
``(B, K)`` arrays, so for small ``K`` the interpreter, not the memory, is the bound.
The same loop compiled with numba runs near memory speed. Every kernel here has a numpy
twin that computes the same thing bit for bit (tests hold them to it); which one a call
runs is :mod:`aligner.jit`'s choice (a small job runs the twins and never pays numba's
~1 s start-up; a big one, or any job once that is paid, the kernels). The kernels compile
on the first call that wants them, so importing this module does not import numba.
No fastmath: results must not depend on it. ``scripts/bench_aligner.py --limits`` measures each against its bound.

- the velocity chain (:func:`velocity_chain`, the default formulation's DP): forward
  pass and backtrack in one compiled call, branch-free vector passes, one byte of
  choice per node;
- the paper / exact chain (:func:`chain_dp`, :func:`chain_sweeps`).
"""
from __future__ import annotations

import numpy as np

from . import jit

#: compiled kernels possible here (numba installed, not disabled); whether a call runs one
#: or its twin is :func:`aligner.jit.wanted`'s choice (the results are the same)
HAVE_NUMBA = jit.available()
#: kernels compile on the first call that wants them (:func:`_compiled`), not at import
njit = jit.kernel


def _compiled() -> None:
    jit.compile_module(__name__)


def velocity_twin_seconds(B: int, m: int, K: int, nd: int) -> float:
    """What :func:`velocity_chain_numpy` takes on ``(B, m, K)`` unaries and ``nd`` advances
    (measured here: ~15 µs of numpy calls per column, plus ~12 ns per candidate)."""
    return m * (15e-6 + 12e-9 * B * K * nd)


def chain_twin_seconds(m: int, n: int) -> float:
    """What :func:`chain_dp_numpy` takes on an ``(m, n)`` chain (measured: ~17 µs per column)."""
    return m * (16e-6 + 10e-9 * n)


#: candidates per column (B nd K) from which the twin's wide layout is the faster (see below)
TWIN_WIDE_COLUMN = 4096


def velocity_forward_numpy(u: np.ndarray, delta: np.ndarray, ds: np.ndarray, pen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward pass of the velocity chain DP with one band centre for the whole batch.

    Args:
        u: ``(B, m, K)`` unary costs; delta: ``(m-1,)`` centre steps; ds: ``(nd,)`` advances
        allowed; pen: ``(B, m-1, nd)`` penalty of each advance at each step.

    Returns:
        ``(D, back)``: final ``(B, K)`` costs and ``(B, m, K)`` int16 chosen advances
        (ties: the first, i.e. smallest, advance).
    """
    # Per column, every advance's candidates side by side, then the first minimum over the
    # advances: the same single addition per candidate and the same choice as comparing
    # advance by advance with a strict < (the first of equal minima), so the same bits.
    # The previous column sits in an infinite padding wide enough for every step, so a
    # predecessor out of the band reads inf. Consecutive advances (how the velocity prior
    # makes them) read it through one sliding-window view made once (no copy per column);
    # others gather. Two layouts, by size (numpy's per-call cost against its per-element):
    # - small columns, (B, K, nd): argmin over the last axis, then the minima picked out;
    # - large ones (the coarse pass: K = the whole reference), (B, nd, K): the minimum is a
    #   reduction over the middle axis (an elementwise loop, fast) and its first index the
    #   highest weight nd - n where a candidate equals it (argmin over that axis is 3-5x
    #   slower): 1.4x faster there, 1.5x slower on small columns.
    B, m, K = u.shape
    ds = np.asarray(ds).astype(np.int64)
    nd = len(ds)
    delta = np.asarray(delta).astype(np.int64)
    D = u[:, 0].copy()
    choice = np.zeros((B, m, K), dtype=np.intp)  # index into ds of the first best advance
    chosen = np.zeros((B, m, K), dtype=bool)  # a finite candidate existed
    pad = max(K, int(ds.max(initial=0) - delta.min(initial=0)), int(delta.max(initial=0) - ds.min(initial=0)))
    padded = np.full((B, K + 2 * pad), np.inf)
    wide = B * nd * K >= TWIN_WIDE_COLUMN
    if nd and bool((np.diff(ds) == 1).all()):
        # windows[b, i, n] = padded[b, i + nd - 1 - n]: candidate (a, n) of step dj, previous
        # level a + dj - ds[0] - n, is windows[b, pad + dj - ds[-1] + a, n]
        windows = np.lib.stride_tricks.sliding_window_view(padded, nd, axis=1)[:, :, ::-1]
        if wide:
            windows = windows.transpose(0, 2, 1)
        gather = None
    else:
        gather = pad + np.arange(K)[:, None] - ds[None, :]  # plus dj: the previous level's index
        if wide:
            gather = gather.T
    if wide:
        cand = np.empty((B, nd, K))
        equal = np.empty((B, nd, K), dtype=bool)
        wtype = np.uint8 if nd < 256 else np.uint32
        weights = (nd - np.arange(nd)).astype(wtype)[:, None]  # the first of equal minima weighs most
        score = np.empty((B, nd, K), dtype=wtype)
        step_pen = pen.transpose(0, 2, 1)[:, :, :, None]  # (B, nd, m-1, 1)
    else:
        cand = np.empty((B, K, nd))
        first = np.arange(B * K) * nd  # flat index of each level's first candidate
        step_pen = pen[:, None]  # (B, 1, m-1, nd)
    for j in range(m - 1):
        dj = int(delta[j])
        padded[:, pad : pad + K] = D
        if gather is None:
            s = pad + dj - int(ds[-1])
            np.add(windows[:, :, s : s + K] if wide else windows[:, s : s + K], step_pen[:, :, j], out=cand)
        else:
            np.add(np.take(padded, gather + dj, axis=1), step_pen[:, :, j], out=cand)
        if wide:
            best = cand.min(axis=1)
            np.equal(cand, best[:, None, :], out=equal)
            np.multiply(equal.view(np.uint8), weights, out=score)
            choice[:, j + 1] = nd - score.max(axis=1)
        else:
            n = cand.argmin(axis=2)
            choice[:, j + 1] = n
            best = cand.reshape(-1)[first + n.reshape(-1)].reshape(B, K)
        np.less(best, np.inf, out=chosen[:, j + 1])
        D = best + u[:, j + 1]
    # no finite candidate: no advance chosen (0), as the advance-by-advance loop leaves it
    back = np.where(chosen, ds[choice], 0).astype(np.int16)
    return D, back


#: advances taken per pass over a column's levels, each in registers (more: several passes)
VELOCITY_SLOTS = 5
#: levels are processed in whole vectors of this many float64 (AVX2), the last one padded
VELOCITY_LANES = 4


@njit(inline="always")
def _velocity_slot(K, dj, d, p, real):  # pragma: no cover - compiled
    """Offset into the padded previous column and penalty of the advance ``d``; a slot
    past the last advance (``not real``) has a candidate that never wins (penalty inf),
    and an advance with no predecessor level reads only the infinite padding (offset
    clamped). Scalars only: an array argument would cost reference counting per column."""
    return np.uint64(K + min(max(dj - d, -K), K)), (p if real else np.inf)


@njit(inline="always")
def _velocity_best(c0, c1, c2, c3, c4, n0, n1, n2, n3, n4, cur, idx):  # pragma: no cover - compiled
    # the twin's strict <, advance by advance in ascending order: a tie keeps the earlier
    # (smaller) advance; compiles to vector compares, mins and blends
    for c, n in ((c0, n0), (c1, n1), (c2, n2), (c3, n3), (c4, n4)):
        k = c < cur
        cur = c if k else cur
        idx = n if k else idx
    return cur, idx


@njit(cache=True, nogil=True)
def _velocity_chain_forward_jit(uf, b, B, m, K, delta, ds, pen, choice, P, V, I):  # pragma: no cover - compiled
    """Forward pass of chain ``b``: ``choice[j, a]`` = index into ``ds`` of the best advance
    into level ``a`` of column ``j`` (-1 where none is finite); returns the row of ``P``
    holding the final costs (``P[row, K:2K]``).

    Column ``j + 1``: ``min_n D[a + delta_j - ds[n]] + pen[b, j, n]``, plus ``u[b, j + 1]``.
    Per column this is one pass over the levels for every :data:`VELOCITY_SLOTS` advances,
    the slots' running best and index held in vector registers (no store and reload
    between advances), the level loop with no branch, no bounds test and no scalar tail:

    - ``P`` ``(2, 2K + Kp)``: the previous and the next column, read from one row and
      written to the other, with ``K`` infinite levels to the left and ``Kp`` to the right
      (``Kp`` = ``K`` rounded up to :data:`VELOCITY_LANES`): every advance is one pass of
      ``Kp`` levels, an out-of-range predecessor an infinite candidate (never strictly
      better: as the twin, which skips it), and the padded levels ``K..Kp-1`` are written
      inf again (their candidates are discarded);
    - ``uf``: the unaries flat, so the padded levels read the next column's (in bounds)
      except in the very last column of the last chain, which runs ``K`` levels;
    - more than :data:`VELOCITY_SLOTS` advances: the running best between passes in ``V, I``;
    - ``min(cur, c)`` is ``select(c < cur, c, cur)``: the twin's strict ``<``, ties keep the
      first (smallest) advance; the same additions in the same order;
    - one flat loop nest with no array views or calls inside (each would cost reference
      counting per column).
    """
    nd = ds.shape[0]
    Kp = choice.shape[1]
    G = VELOCITY_SLOTS
    r = np.uint64(0)
    one = np.uint64(1)
    bu = np.uint64(b)
    Ku = np.uint64(K)
    for a in range(Ku):
        P[r, Ku + a] = uf[bu * np.uint64(m * K) + a]
        choice[0, a] = -1
    for j in range(np.uint64(m - 1)):
        jn = j + one
        w = one - r
        dj = delta[j]
        base = (bu * np.uint64(m) + jn) * Ku
        L = np.uint64(K if (b == B - 1 and jn == m - 1) else Kp)
        if nd > G:  # several passes: the running best in V, I between them
            for i in range(L):
                V[i] = np.inf
                I[i] = -1
        for g in range(0, nd, G):
            t0, t1, t2, t3, t4 = g, min(g + 1, nd - 1), min(g + 2, nd - 1), min(g + 3, nd - 1), min(g + 4, nd - 1)
            o0, p0 = _velocity_slot(K, dj, ds[t0], pen[bu, j, t0], True)
            o1, p1 = _velocity_slot(K, dj, ds[t1], pen[bu, j, t1], g + 1 < nd)
            o2, p2 = _velocity_slot(K, dj, ds[t2], pen[bu, j, t2], g + 2 < nd)
            o3, p3 = _velocity_slot(K, dj, ds[t3], pen[bu, j, t3], g + 3 < nd)
            o4, p4 = _velocity_slot(K, dj, ds[t4], pen[bu, j, t4], g + 4 < nd)
            if nd <= G:  # one pass (the common case): the running best never leaves the registers
                for i in range(L):
                    cur, idx = _velocity_best(P[r, o0 + i] + p0, P[r, o1 + i] + p1, P[r, o2 + i] + p2, P[r, o3 + i] + p3,
                                              P[r, o4 + i] + p4, t0, t1, t2, t3, t4, np.inf, -1)
                    x = cur + uf[base + i]  # loaded unconditionally: a select, not a branch
                    P[w, Ku + i] = x if i < Ku else np.inf
                    choice[jn, i] = idx
            else:
                for i in range(L):
                    V[i], I[i] = _velocity_best(P[r, o0 + i] + p0, P[r, o1 + i] + p1, P[r, o2 + i] + p2, P[r, o3 + i] + p3,
                                                P[r, o4 + i] + p4, t0, t1, t2, t3, t4, V[i], I[i])
        if nd > G:
            for i in range(L):
                x = V[i] + uf[base + i]
                P[w, Ku + i] = x if i < Ku else np.inf
                choice[jn, i] = I[i]
        r = w
    return r


@njit(cache=True, nogil=True)
def _padded_levels(K):  # pragma: no cover - compiled (called from Python too)
    """``K`` rounded up to whole vectors of :data:`VELOCITY_LANES` levels."""
    return -(-K // VELOCITY_LANES) * VELOCITY_LANES


@njit(cache=True, nogil=True)
def _velocity_buffers(K):  # pragma: no cover - compiled
    """The two padded columns ``P`` and the running best ``V, I`` of one chain (see above)."""
    Kp = _padded_levels(K)
    return np.full((2, 2 * K + Kp), np.inf), np.empty(Kp), np.empty(Kp, dtype=np.int64), Kp


@njit(cache=True, nogil=True)
def _velocity_forward_jit(u, delta, ds, pen):  # pragma: no cover - compiled
    B, m, K = u.shape
    back = np.empty((B, m, K), dtype=np.int16)
    out = np.empty((B, K))
    P, V, I, Kp = _velocity_buffers(K)
    choice = np.empty((m, Kp), dtype=np.int32)
    uf = u.reshape(-1)
    for b in range(B):
        r = _velocity_chain_forward_jit(uf, b, B, m, K, delta, ds, pen, choice, P, V, I)
        for j in range(m):
            for a in range(K):
                back[b, j, a] = ds[choice[j, a]] if choice[j, a] >= 0 else 0
        for a in range(K):
            out[b, a] = P[r, K + a]
    return out, back


@njit(cache=True, nogil=True)
def _velocity_chain_jit(u, delta, ds, pen, choice):  # pragma: no cover - compiled
    # Forward and backtrack per chain: the choices of one chain only ((m, Kp) advance
    # indices, one byte each, reused), never a (B, m, K) array, and no Python loop over m.
    B, m, K = u.shape
    P, V, I, Kp = _velocity_buffers(K)
    uf = u.reshape(-1)
    labels = np.zeros((B, m), dtype=np.int64)
    value = np.empty(B)
    for b in range(B):
        r = _velocity_chain_forward_jit(uf, b, B, m, K, delta, ds, pen, choice, P, V, I)
        best = P[r, K]
        lab = 0
        for a in range(1, K):  # np.argmin: the first minimum
            if P[r, K + a] < best:
                best = P[r, K + a]
                lab = a
        value[b] = best
        if not best < np.inf:
            continue  # no labelling within the bounds: the caller says so
        labels[b, m - 1] = lab
        for j in range(m - 1, 0, -1):
            lab = lab + delta[j - 1] - ds[choice[j, lab]]
            labels[b, j - 1] = lab
    return labels, value


def velocity_forward(u: np.ndarray, delta: np.ndarray, ds: np.ndarray, pen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`velocity_forward_numpy`, compiled when :mod:`aligner.jit` wants it (same results)."""
    if not (HAVE_NUMBA and jit.wanted(velocity_twin_seconds(*np.shape(u), len(ds)))):
        with jit.renting():
            return velocity_forward_numpy(u, delta, ds, pen)
    _compiled()
    return _velocity_forward_jit(*_velocity_args(u, delta, ds, pen))


def _velocity_args(u, delta, ds, pen):
    return (np.ascontiguousarray(u, dtype=np.float64), np.ascontiguousarray(delta, dtype=np.int64),
            np.ascontiguousarray(ds, dtype=np.int64), np.ascontiguousarray(pen, dtype=np.float64))


def velocity_chain_numpy(u: np.ndarray, delta: np.ndarray, ds: np.ndarray, pen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The velocity chain DP with one band centre: forward (:func:`velocity_forward_numpy`) and backtrack.

    Returns ``(labels (B, m) int64, value (B,))``: the level of every test frame
    (ties: the smaller advance, then the lower last level) and the optimal energy
    (``inf`` where no labelling fits the bounds; its labels are then meaningless).
    """
    D, back = velocity_forward_numpy(u, delta, ds, pen)
    B, m, _ = back.shape
    labels = np.zeros((B, m), dtype=np.int64)
    last = np.argmin(D, axis=1)
    value = D[np.arange(B), last]
    steps = np.asarray(delta).tolist()
    for b in np.flatnonzero(np.isfinite(value)):  # else no labelling fits: labels stay 0
        # Python ints: a column's step is three scalar operations, a tenth of numpy's per-call
        # cost (one item read per column: the whole choice array as lists costs 10x more)
        item, lab, out = back[b].item, int(last[b]), [0] * m
        for j in range(m - 1, 0, -1):
            out[j] = lab
            lab = lab + steps[j - 1] - item(j, lab)
        out[0] = lab
        labels[b] = out
    return labels, value


def velocity_chain(u: np.ndarray, delta: np.ndarray, ds: np.ndarray, pen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`velocity_chain_numpy`, compiled when :mod:`aligner.jit` wants it (same results, bit for bit)."""
    if not (HAVE_NUMBA and jit.wanted(velocity_twin_seconds(*np.shape(u), len(ds)))):
        with jit.renting():
            return velocity_chain_numpy(u, delta, ds, pen)
    _compiled()
    args = _velocity_args(u, delta, ds, pen)
    K, nd = args[0].shape[2], args[2].shape[0]
    # the choice is stored as an advance index: one byte per node for up to 127 advances;
    # its rows padded to whole vectors of levels (see _velocity_chain_forward_jit)
    back = np.empty((args[0].shape[1], _padded_levels(K)), dtype=np.int8 if nd <= 127 else np.int32)
    return _velocity_chain_jit(*args, back)


# --------------------------------------------------------------------------- chain DP
# The min cut of one reference's graph (paper / exact) as a DP over test frames, see
# aligner.dp. Arguments: shift (m, n) and occ (m-1, n+1) capacities (validated by the
# caller), ``infinite`` (eta = inf: no occlusion move affordable), ``exact``.


def chain_coords_numpy(occ: np.ndarray, n: int, infinite: bool) -> np.ndarray:
    """W[j, a] = sum_{l=1..a} occ[j, l] for labels a in [0, n-1] (levels 0, K-1 never cut)."""
    W = np.zeros((occ.shape[0], n))
    if not infinite and n > 1:
        W[:, 1:] = np.cumsum(occ[:, 1:n], axis=1)
    return W


def _relax_numpy(x: np.ndarray, W: np.ndarray | None, exact: bool) -> np.ndarray:
    """min_a x[a] + P(a, b) for every b (the vertical moves inside one gap of the dual)."""
    if W is None:  # eta = inf: no move across an occlusion edge is affordable
        return x.copy() if exact else np.minimum.accumulate(x)
    down = np.minimum.accumulate((x + W)[::-1])[::-1] - W  # from a >= b: pay W[a] - W[b]
    if exact:
        up = np.minimum.accumulate(x - W) + W  # from a <= b: pay W[b] - W[a]
    else:
        up = np.minimum.accumulate(x)  # the paper's graph: a rise is free
    return np.minimum(up, down)


def _choice_numpy(x: np.ndarray, W: np.ndarray | None, b: int, exact: bool) -> int:
    """The ``a`` that gives :func:`_relax_numpy`'s value at ``b``: the argument the compiled
    scans keep (see :func:`_chain_dp_jit`), found for the one level a backtrack visits.

    A rise (``a <= b``) is the first minimum of the upward scan, a drop (``a >= b``) the
    lowest of the downward one, and where both give the same value the rise: a function of
    the values alone (the same sums as the scans'), so the same labels whatever computes them.
    """
    if W is None:
        return b if exact else int(np.argmin(x[: b + 1]))
    if exact:
        rise = x[: b + 1] - W[: b + 1]
        a_up = int(np.argmin(rise))
        up = rise[a_up] + W[b]
    else:
        a_up = int(np.argmin(x[: b + 1]))
        up = x[a_up]
    drop = x[b:] + W[b:]
    a_down = int(np.argmin(drop))
    return a_up if up <= drop[a_down] - W[b] else b + a_down


def chain_dp_numpy(shift: np.ndarray, occ: np.ndarray, infinite: bool, exact: bool) -> tuple[np.ndarray | None, np.ndarray, float, bool]:
    """Forward distance transforms, backtrack and certificate of one chain.

    Returns ``(gaps (m, n) or None, labels (m,), value, certified)`` (see
    :class:`aligner.dp.ChainSolution`): the gaps only where the certificate fails (the
    relaxation sweeps start from them; a certified chain needs none).
    """
    m, n = shift.shape
    W = None if infinite else chain_coords_numpy(occ, n, infinite)
    gaps = np.zeros((m, n))
    for j in range(m - 1):
        gaps[j + 1] = _relax_numpy(gaps[j] + shift[j], None if W is None else W[j], exact)
    last = gaps[-1] + shift[-1]
    labels = np.empty(m, dtype=np.int64)
    labels[-1] = int(np.argmin(last))
    value = float(last[labels[-1]])
    for j in range(m - 1, 0, -1):  # where the best path to each column's level came from
        labels[j - 1] = _choice_numpy(gaps[j - 1] + shift[j - 1], None if W is None else W[j - 1], int(labels[j]), exact)
    # A leftward dual step is free in the paper graph; if none can lower any gap
    # distance, the forward distances are shortest-path distances (Bellman-Ford's
    # optimality condition) and the prefix labelling is a min cut.
    certified = exact or bool(np.all(gaps[1:-1] <= gaps[2:]))
    return (None if certified else gaps), labels, value, certified


def chain_sweeps_numpy(gaps: np.ndarray, shift: np.ndarray, occ: np.ndarray, infinite: bool, target: float,
                       max_sweeps: int) -> tuple[float, bool]:
    """Backward/forward relaxation sweeps of the paper graph's dual, in place on ``gaps``.

    Returns ``(min-cut value, converged)``.
    """
    m, n = shift.shape
    W = None if infinite else chain_coords_numpy(occ, n, infinite)

    def improve(g: int, cand: np.ndarray) -> bool:
        better = cand < gaps[g] - 1e-12 * (1.0 + np.abs(gaps[g]))
        if better.any():
            gaps[g] = np.minimum(gaps[g], cand)
            return True
        return False

    for _ in range(max_sweeps):
        changed = False
        for g in range(m - 2, 0, -1):  # leftward across column g: gap g+1 -> gap g, free
            changed |= improve(g, _relax_numpy(gaps[g + 1], None if W is None else W[g - 1], False))
        for g in range(1, m):  # rightward across column g-1, paying its shift edge
            changed |= improve(g, _relax_numpy(gaps[g - 1] + shift[g - 1], None if W is None else W[g - 1], False))
        target = min(target, float(np.min(gaps[-1] + shift[-1])))
        if not changed:
            return target, True
    return target, False


@njit(cache=True, nogil=True)
def _chain_coords_jit(occ, n, infinite):  # pragma: no cover - compiled
    W = np.zeros((occ.shape[0], n))
    if not infinite:
        for j in range(occ.shape[0]):
            s = 0.0
            for a in range(1, n):
                s = s + occ[j, a] if a > 1 else occ[j, a]  # cumsum starts at the first term
                W[j, a] = s
    return W


@njit(cache=True, nogil=True)
def _relax_jit(x, W, j, infinite, exact, out, tmp):  # pragma: no cover - compiled
    """:func:`_relax_numpy` of ``x`` with coordinates ``W[j]`` into ``out`` (same operations, same order)."""
    n = x.shape[0]
    if infinite:
        if exact:
            for a in range(n):
                out[a] = x[a]
        else:
            run = x[0]
            for a in range(n):
                run = min(run, x[a])
                out[a] = run
        return
    w = W[j]
    run = x[n - 1] + w[n - 1]
    for a in range(n - 1, -1, -1):  # down: running min of x + W from the top, minus W
        run = min(run, x[a] + w[a])
        tmp[a] = run - w[a]
    if exact:
        run = x[0] - w[0]
        for a in range(n):
            run = min(run, x[a] - w[a])
            out[a] = min(run + w[a], tmp[a])
    else:
        run = x[0]
        for a in range(n):
            run = min(run, x[a])
            out[a] = min(run, tmp[a])


@njit(cache=True, nogil=True)
def _chain_dp_jit(shift, occ, infinite, exact, keep, gaps, choice):  # pragma: no cover - compiled
    """Forward pass, certificate and backtrack of :func:`chain_dp_numpy`, same bits.

    Per column two passes over the levels: upwards (``x`` = previous gaps plus shift, the
    coordinates ``w`` on the fly in the twin's cumsum order, the rise scan with its
    argument), then downwards (the drop scan with its argument, the two combined, the
    certificate). Only two rows of gaps are kept, in ``G`` (rows by parity: no array
    views, whose reference counting would cost more than a short column), and one choice
    per level is written, so the backtrack reads one choice per column instead of taking
    an argmin over every level. ``keep``: ``gaps`` ``(m, n)`` is filled too (the sweeps'
    start); without it the pass stops at the first column that fails the certificate
    (the caller then runs it again, keeping the gaps). Returns ``(labels, value,
    certified)``; labels are meaningless when it stopped.
    """
    m, n = shift.shape
    G = np.zeros((2, n))
    W = np.zeros(n)
    XW = np.empty(n)
    UP = np.empty(n)
    labels = np.zeros(m, dtype=np.int64)
    paper = not exact
    certified = True
    for j in range(m - 1):
        r = j & 1
        t = 1 - r
        ok = True  # the certificate: no gap may rise above the next column's
        if infinite:  # no occlusion move: exact keeps the level, paper may only rise
            run = 0.0
            arg = 0
            for a in range(n):
                xa = G[r, a] + shift[j, a]
                k = exact or a == 0 or xa < run
                run = xa if k else run
                arg = a if k else arg
                G[t, a] = run
                ok &= G[r, a] <= run
                choice[j + 1, a] = arg
        else:
            # upwards
            xa = G[r, 0] + shift[j, 0]
            XW[0] = xa + W[0]
            run = xa - W[0] if exact else xa
            arg = 0
            UP[0] = run + W[0] if exact else run
            choice[j + 1, 0] = 0
            s = 0.0
            for a in range(1, n):
                xa = G[r, a] + shift[j, a]
                s = s + occ[j, a] if a > 1 else occ[j, a]  # cumsum starts at the first term
                W[a] = s
                XW[a] = xa + s
                v = xa - s if exact else xa
                k = v < run  # strict: the first minimum (selects, not branches: no mispredictions)
                run = v if k else run
                arg = a if k else arg
                UP[a] = run + s if exact else run
                choice[j + 1, a] = arg  # the rise's; the drop's replaces it below where it wins
            # downwards (and the certificate)
            run = XW[n - 1]
            arg = n - 1
            for i in range(n):
                a = n - 1 - i
                v = XW[a]
                k = v <= run  # <=: the lowest minimum
                run = v if k else run
                arg = a if k else arg
                d = run - W[a]
                u = UP[a]
                rise = u <= d  # a tie goes to the rise
                g = u if rise else d
                G[t, a] = g
                ok &= G[r, a] <= g
                if not rise:
                    choice[j + 1, a] = arg
        if paper and j >= 1 and not ok:
            certified = False
            if not keep:
                return labels, np.nan, False
        if keep:
            for a in range(n):
                gaps[j + 1, a] = G[t, a]
    r = (m - 1) & 1
    best = G[r, 0] + shift[m - 1, 0]
    arg = 0
    for a in range(1, n):
        v = G[r, a] + shift[m - 1, a]
        if v < best:
            best = v
            arg = a
    labels[m - 1] = arg
    for j in range(m - 1, 0, -1):
        labels[j - 1] = choice[j, labels[j]]
    return labels, best, certified


@njit(cache=True, nogil=True)
def _improve_jit(gaps, g, cand):  # pragma: no cover - compiled
    n = cand.shape[0]
    better = False
    for a in range(n):
        if cand[a] < gaps[g, a] - 1e-12 * (1.0 + abs(gaps[g, a])):
            better = True
            break
    if better:
        for a in range(n):
            if cand[a] < gaps[g, a]:
                gaps[g, a] = cand[a]
    return better


@njit(cache=True, nogil=True)
def _chain_sweeps_jit(gaps, shift, occ, infinite, target, max_sweeps):  # pragma: no cover - compiled
    m, n = shift.shape
    W = _chain_coords_jit(occ, n, infinite)
    x = np.empty(n)
    cand = np.empty(n)
    tmp = np.empty(n)
    for _ in range(max_sweeps):
        changed = False
        for g in range(m - 2, 0, -1):
            for a in range(n):
                x[a] = gaps[g + 1, a]
            _relax_jit(x, W, g - 1, infinite, False, cand, tmp)
            changed |= _improve_jit(gaps, g, cand)
        for g in range(1, m):
            for a in range(n):
                x[a] = gaps[g - 1, a] + shift[g - 1, a]
            _relax_jit(x, W, g - 1, infinite, False, cand, tmp)
            changed |= _improve_jit(gaps, g, cand)
        for a in range(n):
            v = gaps[m - 1, a] + shift[m - 1, a]
            if v < target:
                target = v
        if not changed:
            return target, True
    return target, False


def chain_dp(shift: np.ndarray, occ: np.ndarray, infinite: bool, exact: bool) -> tuple[np.ndarray | None, np.ndarray, float, bool]:
    """:func:`chain_dp_numpy`, compiled when :mod:`aligner.jit` wants it (same results, bit for bit)."""
    if not (HAVE_NUMBA and jit.wanted(chain_twin_seconds(*np.shape(shift)))):
        with jit.renting():
            return chain_dp_numpy(shift, occ, infinite, exact)
    _compiled()
    m, n = np.shape(shift)
    args = (np.ascontiguousarray(shift, dtype=np.float64), np.ascontiguousarray(occ, dtype=np.float64).reshape(-1, n + 1),
            bool(infinite), bool(exact))
    # a level index per node: two bytes while they fit (the choices are the pass's only writes)
    choice = np.empty((m, n), dtype=np.int16 if n <= np.iinfo(np.int16).max else np.int64)
    labels, value, certified = _chain_dp_jit(*args, False, np.empty((0, n)), choice)
    gaps = None
    if not certified:  # stopped where the certificate failed: again, keeping every gap (the sweeps' start)
        gaps = np.zeros((m, n))
        labels, value, certified = _chain_dp_jit(*args, True, gaps, choice)
    return gaps, labels, float(value), bool(certified)


def chain_sweeps(gaps: np.ndarray, shift: np.ndarray, occ: np.ndarray, infinite: bool, target: float,
                 max_sweeps: int) -> tuple[float, bool]:
    """:func:`chain_sweeps_numpy`, compiled when :mod:`aligner.jit` wants it (same results, bit for bit)."""
    if not (HAVE_NUMBA and jit.wanted(2 * min(max_sweeps, 4) * chain_twin_seconds(*np.shape(shift)))):
        with jit.renting():
            return chain_sweeps_numpy(gaps, shift, occ, infinite, target, max_sweeps)
    _compiled()
    t, ok = _chain_sweeps_jit(
        gaps, np.ascontiguousarray(shift, dtype=np.float64),
        np.ascontiguousarray(occ, dtype=np.float64).reshape(-1, shift.shape[1] + 1),
        bool(infinite), float(target), int(max_sweeps),
    )
    return float(t), bool(ok)
