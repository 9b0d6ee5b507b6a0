"""The whole-matrix search of the default formulation: exact, global, with no-match states.

One chain over the test frames ``j = 0 .. m-1``. Its states at a frame are every frame of
every reference (the references side by side, ``S`` states in all) and one *hidden* state,
"no reference frame matches here" (Naseer et al., AAAI 2014). Costs are integers
(:mod:`aligner.sequence_costs` makes them), so every sum is exact and every order of
summing gives the same bits: the compiled kernels and their numpy twins agree exactly.

Moves from frame ``j - 1`` to ``j``:

- **advance** ``0 .. d_max`` frames within one reference, free (Naseer's fan-out: a test
  run may stand still, crawl or run at up to ``d_max`` times the reference's speed, and the
  sequence costs already prefer the lines the data supports);
- **to and from hidden**, free; the hidden state costs ``hidden`` per frame, so a stretch
  goes hidden only where no reference frame in reach is cheaper than that;
- **jump** from the best state of frame ``j - 1`` to any reference frame, at ``jump``: a
  test that skips ahead, goes back, or moves to another reference.

The path may start and end anywhere (no cost for where the test begins in a reference).
Every move's cost is the same read backwards, so the chain run on the reversed problem
(frames and references reversed) gives the cost-to-go, and ``forward + backward - node``
is each state's *min-marginal*: the cost of the best path forced through it. The
confidences of :mod:`aligner.global_align` are differences of min-marginals.

Memory: the backward pass keeps its ``(m, S)`` int32 values, the forward pass one byte of
choice per state and frame; everything else is ``O(S)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import jit

HAVE_NUMBA = jit.available()
njit = jit.kernel
#: the marginals' frames run on every core when compiled (each frame is its own: no order
#: to change a bit); numba's prange is put here when the kernels are compiled
prange = range
#: below this many bytes of forward values (int32 per state and frame) the forward and
#: backward passes run at once on two cores and the marginals on all; above, one serial
#: pass that keeps only the current frame's values (memory over time)
PARALLEL_BYTES = 256 * 2**20

#: choice codes after the advances 0 .. d_max: came from the hidden state, jumped
FROM_HIDDEN, JUMPED = 254, 255
#: the largest fan-out the one-byte choices hold
MAX_ADVANCE = 250
#: |values| the int32 backward values must stay within (checked before the passes)
INT32_LIMIT = 2**31 - 1


class GlobalDPError(ValueError):
    """Inputs the whole-matrix DP cannot take; the message names them."""


@dataclass
class GlobalPath:
    """The optimum path and each frame's min-marginals.

    Attributes:
        state: ``(m,)`` state of the optimum path per test frame (-1: hidden).
        value: its total cost (the optimum).
        best_state: ``(m,)`` the match state of lowest min-marginal per frame.
        best_marginal: ``(m,)`` that min-marginal.
        far_marginal: ``(m,)`` the lowest min-marginal of a match state farther than
            ``window`` frames from ``best_state`` (or in another reference).
        hidden_marginal: ``(m,)`` the hidden state's min-marginal.
        block_state, block_marginal: ``(N, m)`` per reference its best match state and
            min-marginal.
        cand_state, cand_marginal: ``(m, candidates)`` the match states of lowest
            min-marginal with suppression, best first: each more than ``window`` frames
            from every earlier one in its reference (ties: the lower state); -1 / the
            int64 maximum where fewer states are left. ``cand_state[:, 0]`` is
            ``best_state`` and ``cand_marginal[:, 1]`` is ``far_marginal``.
    """

    state: np.ndarray
    value: int
    best_state: np.ndarray
    best_marginal: np.ndarray
    far_marginal: np.ndarray
    hidden_marginal: np.ndarray
    block_state: np.ndarray
    block_marginal: np.ndarray
    cand_state: np.ndarray
    cand_marginal: np.ndarray


def twin_seconds(m: int, S: int, d_max: int) -> float:
    """What the numpy twins take on ``m x S`` (measured here: ~6 µs a numpy call, ~2 ns an element)."""
    return 2 * m * (4 * (d_max + 6) * 6e-6 + (d_max + 8) * S * 2e-9)


# --------------------------------------------------------------------------- compiled kernels


@njit(cache=True, nogil=True)
def _values_kernel(cost, lo, d_max, hidden, jump, out):  # pragma: no cover - compiled
    m, S = cost.shape
    F = np.empty(S, np.int64)
    G = np.empty(S, np.int64)
    hid = np.empty(m, np.int64)
    for s in range(S):
        F[s] = cost[0, s]
        out[0, s] = F[s]
    FH = np.int64(hidden)
    hid[0] = FH
    for j in range(1, m):
        fmin = F[0]
        for s in range(1, S):
            if F[s] < fmin:
                fmin = F[s]
        for s in range(S):
            best = F[s]
            dd = min(d_max, s - lo[s])
            for d in range(1, dd + 1):
                if F[s - d] < best:
                    best = F[s - d]
            if FH < best:
                best = FH
            if fmin + jump < best:
                best = fmin + jump
            G[s] = best + cost[j, s]
        FH = min(FH, fmin) + hidden
        hid[j] = FH
        for s in range(S):
            F[s] = G[s]
            out[j, s] = G[s]
    return hid


@njit(cache=True, nogil=True)
def _forward_step(cost, lo, d_max, hidden, jump, j, F, G, FH, choice, prev_best, hidden_from):  # pragma: no cover - compiled
    """Frame ``j``'s forward values into ``F`` (from frame ``j - 1``'s), its choices; returns its hidden value."""
    S = cost.shape[1]
    fmin = F[0]
    arg = 0
    for s in range(1, S):
        if F[s] < fmin:
            fmin = F[s]
            arg = s
    prev_best[j] = arg
    for s in range(S):
        best = F[s]
        c = 0
        dd = min(d_max, s - lo[s])
        for d in range(1, dd + 1):
            if F[s - d] < best:
                best = F[s - d]
                c = d
        if FH < best:
            best = FH
            c = FROM_HIDDEN
        if fmin + jump < best:
            best = fmin + jump
            c = JUMPED
        G[s] = best + cost[j, s]
        choice[j, s] = c
    if FH <= fmin:
        hidden_from[j] = 0
        FH = FH + hidden
    else:
        hidden_from[j] = 1
        FH = fmin + hidden
    for s in range(S):
        F[s] = G[s]
    return FH


@njit(cache=True, nogil=True)
def _row_marginals(cost, j, F, FH, hidden, back_vals, back_hidden, block_of, n_blocks, window,
                   best_state, best_marg, far_marg, hid_marg, block_state, block_marg, cand_state, cand_marg):  # pragma: no cover - compiled
    """Frame ``j``'s min-marginals (forward ``F`` + backward - node) and candidates."""
    m, S = cost.shape
    # the candidates: greedy suppression visits the states in (marginal, state) order and
    # each pick suppresses at most 2 * window others, so the n_cand picks lie among the
    # n_cand * (2 * window + 1) lowest: a sorted buffer of those, filled in one scan
    n_cand = cand_state.shape[1]
    B = min(S, n_cand * (2 * window + 1))
    bv = np.empty(B, np.int64)
    bst = np.empty(B, np.int64)
    jb = m - 1 - j
    bs = 0
    bm = np.int64(0)
    for b in range(n_blocks):
        block_marg[b, j] = np.iinfo(np.int64).max
        block_state[b, j] = -1
    nb = 0
    for s in range(S):
        mm = np.int64(F[s]) + np.int64(back_vals[jb, S - 1 - s]) - cost[j, s]
        if s == 0 or mm < bm:
            bm = mm
            bs = s
        b = block_of[s]
        if mm < block_marg[b, j]:
            block_marg[b, j] = mm
            block_state[b, j] = s
        # into the buffer if it beats its last (a tie ranks after: its state is higher)
        if nb < B or mm < bv[nb - 1]:
            p = nb if nb < B else B - 1
            while p > 0 and bv[p - 1] > mm:
                if p < B:
                    bv[p] = bv[p - 1]
                    bst[p] = bst[p - 1]
                p -= 1
            bv[p] = mm
            bst[p] = s
            if nb < B:
                nb += 1
    nc = 0
    for q in range(nb):
        s = bst[q]
        free = True
        for c in range(nc):
            t = cand_state[j, c]
            if block_of[t] == block_of[s] and abs(t - s) <= window:
                free = False
                break
        if free:
            cand_state[j, nc] = s
            cand_marg[j, nc] = bv[q]
            nc += 1
            if nc == n_cand:
                break
    for c in range(nc, n_cand):
        cand_state[j, c] = -1
        cand_marg[j, c] = np.iinfo(np.int64).max
    best_state[j] = bs
    best_marg[j] = bm
    if n_cand >= 2:
        # the second candidate is the best state outside the first's window: no second scan
        far_marg[j] = cand_marg[j, 1]
    else:
        fm = np.iinfo(np.int64).max
        for s in range(S):
            if block_of[s] == block_of[bs] and abs(s - bs) <= window:
                continue
            mm = np.int64(F[s]) + np.int64(back_vals[jb, S - 1 - s]) - cost[j, s]
            if mm < fm:
                fm = mm
        far_marg[j] = fm
    hid_marg[j] = FH + back_hidden[jb] - hidden


@njit(cache=True, nogil=True)
def _forward_kernel(cost, lo, d_max, hidden, jump, back_vals, back_hidden, block_of, n_blocks, window,
                    choice, prev_best, hidden_from, best_state, best_marg, far_marg, hid_marg,
                    block_state, block_marg, cand_state, cand_marg):  # pragma: no cover - compiled
    # the serial pass: each frame's values, then at once its marginals (O(S) memory)
    m, S = cost.shape
    F = np.empty(S, np.int64)
    G = np.empty(S, np.int64)
    FH = np.int64(hidden)
    for s in range(S):
        F[s] = cost[0, s]
    for j in range(m):
        if j > 0:
            FH = _forward_step(cost, lo, d_max, hidden, jump, j, F, G, FH, choice, prev_best, hidden_from)
        _row_marginals(cost, j, F, FH, hidden, back_vals, back_hidden, block_of, n_blocks, window,
                       best_state, best_marg, far_marg, hid_marg, block_state, block_marg, cand_state, cand_marg)
    return FH


@njit(cache=True, nogil=True)
def _forward_values_kernel(cost, lo, d_max, hidden, jump, fwd_vals, fwd_hidden, choice, prev_best,
                           hidden_from):  # pragma: no cover - compiled
    # the forward pass alone, its values kept (while the backward pass runs on another core)
    m, S = cost.shape
    F = np.empty(S, np.int64)
    G = np.empty(S, np.int64)
    FH = np.int64(hidden)
    for s in range(S):
        F[s] = cost[0, s]
    for j in range(m):
        if j > 0:
            FH = _forward_step(cost, lo, d_max, hidden, jump, j, F, G, FH, choice, prev_best, hidden_from)
        for s in range(S):
            fwd_vals[j, s] = F[s]
        fwd_hidden[j] = FH
    return FH


@njit(cache=True, nogil=True, parallel=True)
def _marginals_kernel(cost, fwd_vals, fwd_hidden, hidden, back_vals, back_hidden, block_of, n_blocks, window,
                      best_state, best_marg, far_marg, hid_marg, block_state, block_marg, cand_state,
                      cand_marg):  # pragma: no cover - compiled
    # every frame's marginals are its own: frames on every core
    for jj in prange(cost.shape[0]):
        j = np.int64(jj)
        _row_marginals(cost, j, fwd_vals[j], fwd_hidden[j], hidden, back_vals, back_hidden, block_of, n_blocks,
                       window, best_state, best_marg, far_marg, hid_marg, block_state, block_marg, cand_state, cand_marg)


# --------------------------------------------------------------------------- numpy twins


def _values_numpy(cost: np.ndarray, lo: np.ndarray, d_max: int, hidden: int, jump: int, out: np.ndarray) -> np.ndarray:
    m, S = cost.shape
    F = cost[0].astype(np.int64)
    out[0] = F
    hid = np.empty(m, np.int64)
    FH = np.int64(hidden)
    hid[0] = FH
    reach = np.arange(S) - lo  # how far back each state may look within its reference
    for j in range(1, m):
        fmin = F.min()
        best = F.copy()
        for d in range(1, d_max + 1):
            cand = np.empty(S, np.int64)
            cand[:d] = np.iinfo(np.int64).max
            cand[d:] = F[:-d]
            ok = (reach >= d) & (cand < best)
            best = np.where(ok, cand, best)
        best = np.minimum(best, FH)
        best = np.minimum(best, fmin + jump)
        F = best + cost[j]
        FH = min(FH, fmin) + hidden
        hid[j] = FH
        out[j] = F
    return hid


def _forward_numpy(cost, lo, d_max, hidden, jump, back_vals, back_hidden, block_of, n_blocks, window,
                   choice, prev_best, hidden_from, best_state, best_marg, far_marg, hid_marg, block_state, block_marg,
                   cand_state, cand_marg):
    m, S = cost.shape
    n_cand = cand_state.shape[1]
    F = cost[0].astype(np.int64)
    FH = np.int64(hidden)
    reach = np.arange(S) - lo
    idx = np.arange(S)
    big = np.iinfo(np.int64).max
    starts = np.flatnonzero(np.r_[True, block_of[1:] != block_of[:-1]])
    for j in range(m):
        if j > 0:
            arg = int(np.argmin(F))
            fmin = F[arg]
            prev_best[j] = arg
            best = F.copy()
            c = np.zeros(S, np.uint8)
            for d in range(1, d_max + 1):
                cand = np.empty(S, np.int64)
                cand[:d] = big
                cand[d:] = F[:-d]
                ok = (reach >= d) & (cand < best)
                best = np.where(ok, cand, best)
                c[ok] = d
            ok = FH < best
            best = np.where(ok, FH, best)
            c[ok] = FROM_HIDDEN
            ok = fmin + jump < best
            best = np.where(ok, fmin + jump, best)
            c[ok] = JUMPED
            choice[j] = c
            if FH <= fmin:
                hidden_from[j] = 0
                FH = FH + hidden
            else:
                hidden_from[j] = 1
                FH = fmin + hidden
            F = best + cost[j]
        jb = m - 1 - j
        mm = F + back_vals[jb, ::-1] - cost[j]
        bs = int(np.argmin(mm))
        best_state[j] = bs
        best_marg[j] = mm[bs]
        for b in range(n_blocks):
            a = starts[b]
            e = starts[b + 1] if b + 1 < n_blocks else S
            k = int(np.argmin(mm[a:e]))
            block_state[b, j] = a + k
            block_marg[b, j] = mm[a + k]
        near = (block_of == block_of[bs]) & (np.abs(idx - bs) <= window)
        far_marg[j] = mm[~near].min() if (~near).any() else big
        # the candidates by plain greedy suppression over the whole row (argmin: the lowest
        # state among equal marginals, the kernel's tie rule)
        alive = np.ones(S, bool)
        cand_state[j] = -1
        cand_marg[j] = big
        for c in range(n_cand):
            if not alive.any():
                break
            t = int(np.argmin(np.where(alive, mm, big)))
            cand_state[j, c] = t
            cand_marg[j, c] = mm[t]
            alive &= ~((block_of == block_of[t]) & (np.abs(idx - t) <= window))
        hid_marg[j] = FH + back_hidden[jb] - hidden
    return FH


# --------------------------------------------------------------------------- the search


def check_costs(cost: np.ndarray, lengths: tuple[int, ...], d_max: int, hidden: int, jump: int) -> np.ndarray:
    cost = np.asarray(cost)
    if cost.ndim != 2 or 0 in cost.shape:
        raise GlobalDPError(f"cost must be a non-empty (m, S) array, got shape {cost.shape}")
    if cost.dtype != np.int32:
        raise GlobalDPError(f"cost must be int32 (the sums must be exact), got {cost.dtype}")
    if sum(lengths) != cost.shape[1] or min(lengths) < 1:
        raise GlobalDPError(f"reference lengths {lengths} must be positive and sum to the cost's {cost.shape[1]} states")
    if not (0 <= d_max <= MAX_ADVANCE):
        raise GlobalDPError(f"d_max must be in 0..{MAX_ADVANCE}, got {d_max}")
    for name, v in (("hidden", hidden), ("jump", jump)):
        if abs(int(v)) > 2**20:
            raise GlobalDPError(f"{name} cost {v} is out of range (|cost| <= 2**20 in cost units)")
    bound = (int(np.abs(cost).max()) + abs(int(hidden)) + abs(int(jump))) * cost.shape[0]
    if bound >= INT32_LIMIT:
        raise GlobalDPError(f"costs too large for the int32 backward values ({cost.shape[0]} frames x "
                            f"{int(np.abs(cost).max())}); quantise them more coarsely")
    return cost


def search(cost: np.ndarray, lengths: tuple[int, ...], *, d_max: int, hidden: int, jump: int, window: int,
           candidates: int = 12, parallel: bool | None = None) -> GlobalPath:
    """The optimum path through ``(m, S)`` int32 costs of references of ``lengths`` frames
    side by side, every frame's min-marginals (module docstring) and its ``candidates``
    best states by min-marginal, suppressed within ``window`` (:class:`GlobalPath`).
    ``parallel`` (compiled kernels only; default: below :data:`PARALLEL_BYTES`): the two
    passes at once and the marginals on every core, at 4 more bytes a cell; the same bits."""
    if int(candidates) < 1 or int(window) < 0:
        raise GlobalDPError(f"need candidates >= 1 and window >= 0, got {candidates}, {window}")
    cost = check_costs(cost, tuple(int(v) for v in lengths), int(d_max), int(hidden), int(jump))
    m, S = cost.shape
    N = len(lengths)
    block_of = np.repeat(np.arange(N), lengths).astype(np.int64)
    lo = np.repeat(np.cumsum((0,) + tuple(lengths))[:-1], lengths).astype(np.int64)
    # the reversed problem: frames reversed, and every reference reversed in place, so that
    # "advance" keeps its meaning; reversing the whole state axis reverses the references'
    # order too, which is harmless (the moves between references are symmetric)
    rev = cost[::-1, ::-1]  # a view: the kernels read any strides
    lo_rev = np.repeat(np.cumsum((0,) + tuple(lengths[::-1]))[:-1], lengths[::-1]).astype(np.int64)
    back_vals = np.empty((m, S), np.int32)
    compiled = HAVE_NUMBA and jit.wanted(twin_seconds(m, S, d_max))
    outs = dict(
        choice=np.zeros((m, S), np.uint8), prev_best=np.zeros(m, np.int64), hidden_from=np.zeros(m, np.uint8),
        best_state=np.zeros(m, np.int64), best_marg=np.zeros(m, np.int64), far_marg=np.zeros(m, np.int64),
        hid_marg=np.zeros(m, np.int64), block_state=np.zeros((N, m), np.int64), block_marg=np.zeros((N, m), np.int64),
        cand_state=np.zeros((m, int(candidates)), np.int64), cand_marg=np.zeros((m, int(candidates)), np.int64),
    )
    args = (int(d_max), np.int64(hidden), np.int64(jump))
    if compiled:
        global prange
        from numba import prange

        jit.compile_module(__name__)
        if parallel is None:
            parallel = m * S * 4 <= PARALLEL_BYTES
        if parallel:
            from concurrent.futures import ThreadPoolExecutor

            fwd_vals = np.empty((m, S), np.int32)
            fwd_hidden = np.empty(m, np.int64)
            with ThreadPoolExecutor(2) as pool:  # the kernels release the GIL
                back = pool.submit(_values_kernel, rev, lo_rev, *args, back_vals)
                fwd = pool.submit(_forward_values_kernel, cost, lo, *args, fwd_vals, fwd_hidden, outs["choice"],
                                  outs["prev_best"], outs["hidden_from"])
                back_hidden, FH = back.result(), fwd.result()
            o = outs
            _marginals_kernel(cost, fwd_vals, fwd_hidden, args[1], back_vals, back_hidden, block_of, N, int(window),
                              o["best_state"], o["best_marg"], o["far_marg"], o["hid_marg"], o["block_state"],
                              o["block_marg"], o["cand_state"], o["cand_marg"])
            del fwd_vals
        else:
            back_hidden = _values_kernel(rev, lo_rev, *args, back_vals)
            FH = _forward_kernel(cost, lo, *args, back_vals, back_hidden, block_of, N, int(window), *outs.values())
    else:
        with jit.renting():
            back_hidden = _values_numpy(rev, lo_rev, *args, back_vals)
            FH = _forward_numpy(cost, lo, *args, back_vals, back_hidden, block_of, N, int(window), *outs.values())
    # the optimum's value is every frame's best min-marginal (hidden included)
    value = int(min(outs["best_marg"][-1], outs["hid_marg"][-1]))
    state = _backtrack(cost, outs["choice"], outs["prev_best"], outs["hidden_from"], int(FH), outs, lo)
    return GlobalPath(state=state, value=value, best_state=outs["best_state"], best_marginal=outs["best_marg"],
                      far_marginal=outs["far_marg"], hidden_marginal=outs["hid_marg"],
                      block_state=outs["block_state"], block_marginal=outs["block_marg"],
                      cand_state=outs["cand_state"], cand_marginal=outs["cand_marg"])


def _backtrack(cost, choice, prev_best, hidden_from, FH, outs, lo) -> np.ndarray:
    m, S = cost.shape
    state = np.empty(m, np.int64)
    # at the last frame the forward values are the min-marginals (nothing follows)
    last_match = int(outs["best_marg"][-1])
    s = -1 if FH <= last_match else int(outs["best_state"][-1])
    for j in range(m - 1, -1, -1):
        state[j] = s
        if j == 0:
            break
        if s < 0:
            s = -1 if hidden_from[j] == 0 else int(prev_best[j])
        else:
            c = int(choice[j, s])
            if c == FROM_HIDDEN:
                s = -1
            elif c == JUMPED:
                s = int(prev_best[j])
            else:
                s = s - c
    return state


def path_energy(cost: np.ndarray, lengths: tuple[int, ...], state: np.ndarray, *, d_max: int, hidden: int, jump: int) -> int:
    """The cost of any path (``state`` per frame, -1 hidden) under the model: nodes, plus a
    jump wherever a move is not an advance within one reference (what the model charges
    for it; a move out of or into hidden is free)."""
    state = np.asarray(state, dtype=np.int64)
    rows = np.arange(len(state))
    matched = state >= 0
    total = int(cost[rows[matched], state[matched]].astype(np.int64).sum()) + int(hidden) * int((~matched).sum())
    return total + int(jump) * jump_count(lengths, state, d_max)


def jump_count(lengths: tuple[int, ...], state: np.ndarray, d_max: int) -> int:
    """The moves of a path between two matched frames that are not an advance of ``0 ..
    d_max`` within one reference: the jumps the model charges for."""
    state = np.asarray(state, dtype=np.int64)
    lo = np.repeat(np.cumsum((0,) + tuple(lengths))[:-1], lengths)
    a, b = state[:-1], state[1:]
    both = (a >= 0) & (b >= 0)
    adv = b - a
    same = (lo[np.maximum(a, 0)] == lo[np.maximum(b, 0)]) & (adv >= 0) & (adv <= d_max)
    return int((both & ~same).sum())


__all__ = ["GlobalDPError", "GlobalPath", "search", "path_energy", "jump_count", "FROM_HIDDEN", "JUMPED"]
