"""The cost volume of eq. (1): C[i, j, k] = 1 - cos(A_{x_j}, A_{y_i, j+k}).

Node ``(i, j, k)`` of the flow network means "test frame ``j`` matches frame ``j + k``
of reference ``i``", ``k`` in ``[-k_max, k_max]``, stored at index ``k + k_max`` of
the last axis (so the volume is ``(N, m, 2 k_max + 1)``).

Conventions (every matcher that reads this volume relies on them):
- cosine distance, in ``[0, 2]``, lower is better;
- where ``j + k`` falls outside reference ``i`` the node still exists (the network is a
  full box) and gets :data:`OUTSIDE_COST` = 2.0, the worst cosine distance, so the cut
  avoids it whenever an inside node is anywhere near as good;
- a descriptor of zero norm (a blank frame gives an all-zero HOG) has no direction:
  its cosine with anything, itself included, is taken as 0, i.e. cost 1.0 — "no
  evidence either way", the cost of two orthogonal descriptors.

Only the band ``|f - j| <= k_max`` of the similarity matrix is ever used, and a node's
cost is the same to the last bit whatever k_max, band, block or other nodes it is
computed with. Two computations, each with that property:

- :func:`cost_volume` (the paper's and the exact graph's volume around the diagonal)
  multiplies in BLAS tiles of fixed shapes along the diagonal (:func:`_band_dots`);
- :func:`band_cost` (a band of any centres: the default velocity path) runs a compiled
  kernel (numba) or its numpy twin, the same bits either way (:mod:`aligner.jit` chooses:
  the twin for a small job, which then never loads numba), that sums each node's dot
  product in one fixed order (:data:`LANES`) and only for the band's nodes.

Why not the kernel for both: it runs up to 2.2x faster than the tiles at k_max 5 (it
computes no product the band does not need; as fast at k_max 50), but loading numba costs ~1 s once per process, and the
paper's volume is otherwise computed without numba: on Gardens Point that start-up made
``placematch align --formulation paper --k-max 5`` 3x slower end to end (0.67 -> 2.0 s
with its descriptors cached), for a volume that takes 0.045 s. The velocity path loads
numba for its DP anyway. The two give the same costs within ~1e-6, not the same bits.
Products and sums run in float32 when the descriptors are float32 (HOG is), which changes
costs by ~1e-7; the volume is returned as float64.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from . import jit

#: cost of a node whose reference frame ``j + k`` does not exist (worst cosine distance)
OUTSIDE_COST = 2.0
#: cost of a pair where one descriptor has zero norm (cosine taken as 0)
ZERO_NORM_COST = 1.0


class CostError(ValueError):
    """Descriptors or parameters that cannot make a cost volume; the message names them."""


def check_k_max(k_max: object, name: str = "k_max") -> int:
    """``k_max`` as a non-negative int, or a :class:`CostError` naming it."""
    if isinstance(k_max, bool) or not isinstance(k_max, (int, np.integer)):
        raise CostError(f"{name} must be a non-negative integer, got {k_max!r}")
    if k_max < 0:
        raise CostError(f"{name} must be >= 0, got {k_max}")
    return int(k_max)


def check_descriptors(desc: object, name: str, *, finite: bool = True) -> np.ndarray:
    """A ``(n, D)`` real, finite, non-empty descriptor array, or an error naming ``name``.

    ``finite=False`` skips the pass over the values (a caller that reads them anyway
    checks them on the way, see :func:`cost_volume`)."""
    arr = np.asarray(desc)
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise CostError(f"{name}: descriptors must be a real numeric array, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise CostError(f"{name}: descriptors must be a 2-D (frames, length) array, got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise CostError(f"{name}: no descriptors (0 frames)")
    if arr.shape[1] == 0:
        raise CostError(f"{name}: descriptors have length 0")
    # One summing pass (no mask) clears finite input (NaN/inf always reach the sum;
    # an overflowing sum only costs the exact check).
    if finite and np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr.sum()) and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise CostError(f"{name}: descriptor of frame {bad[0]} has a non-finite value ({arr[bad[0], bad[1]]}) at {bad[1]}")
    return arr


def check_inputs(test_desc: object, ref_descs: Sequence[object], k_max: object, *,
                 finite: bool = True) -> tuple[np.ndarray, list[np.ndarray], int]:
    """Validate everything :func:`cost_volume` takes, before any work (``finite``: see
    :func:`check_descriptors`)."""
    test = check_descriptors(test_desc, "test", finite=finite)
    if isinstance(ref_descs, np.ndarray) and ref_descs.ndim == 2:
        raise CostError("references must be a list of (n_i, D) arrays, got one 2-D array (wrap it in a list)")
    refs = list(ref_descs)
    if not refs:
        raise CostError("references: no reference sequences given")
    refs = [check_descriptors(r, f"reference {i}", finite=finite) for i, r in enumerate(refs)]
    for i, r in enumerate(refs):
        if r.shape[1] != test.shape[1]:
            raise CostError(
                f"reference {i}: descriptor length {r.shape[1]} differs from the test's {test.shape[1]}"
            )
    return test, refs, check_k_max(k_max)


#: Every dot product <x, y> is summed in one fixed order, whatever k_max, band, block or
#: machine: in steps of 2 LANES elements, lane ``l`` adds ``x[b+l] y[b+l] + x[b+L+l]
#: y[b+L+l]`` (``L`` = LANES) to its sum, the last ``D % 2L`` products go round the
#: lanes one at a time, all in the descriptors' dtype; then the lanes are added in
#: order 0, 1, .. So a node's cost is a function of its two descriptors only, never of
#: which other nodes are computed with it (BLAS results change in the last bit with the
#: product's shape, which is why this is not a matrix product).
#: 16 lanes: the compiled loop runs as two 8-wide vector registers per pair (numba does
#: not vectorise 8), and the partial sums make it more accurate than one running sum.
LANES = 16
#: test rows x reference rows per compiled micro-kernel: the test rows' loads are shared
#: by the reference rows and back. 2 x 4 was the fastest of 1x4, 2x2, 2x3, 3x3, 4x2 and
#: 4x4 over k_max 1..50 at D = 4000 (within 10 % of 4x4 at k_max 50, faster below);
#: it changes no value.
MICRO_ROWS, MICRO_REFS = 2, 4


@jit.kernel(cache=True, nogil=True)
def _dots_2x4(x0, x1, y0, y1, y2, y3, out):  # pragma: no cover - compiled (see _compiled)
    """``out[s * 2 + r] = <x_r, y_s>`` in the order of :data:`LANES`.

    Compiled, the lane loop becomes vector multiplies and adds (no fastmath: every lane
    is still the same multiplies and adds in the same order); ``acc`` must be allocated
    here, where LLVM can see that it aliases nothing, or the loop stays scalar. ``acc``
    stays in memory all the same (numba vectorises no scalar accumulators), so each
    step adds two products before it touches ``acc``: half the loads and stores.
    """
    D = x0.shape[0]
    acc = np.zeros((8, LANES), dtype=x0.dtype)
    for q in range(D // (2 * LANES)):
        b = q * 2 * LANES
        for lane in range(LANES):
            p0, q0 = x0[b + lane], x0[b + LANES + lane]
            p1, q1 = x1[b + lane], x1[b + LANES + lane]
            c, e = y0[b + lane], y0[b + LANES + lane]
            acc[0, lane] += p0 * c + q0 * e
            acc[1, lane] += p1 * c + q1 * e
            c, e = y1[b + lane], y1[b + LANES + lane]
            acc[2, lane] += p0 * c + q0 * e
            acc[3, lane] += p1 * c + q1 * e
            c, e = y2[b + lane], y2[b + LANES + lane]
            acc[4, lane] += p0 * c + q0 * e
            acc[5, lane] += p1 * c + q1 * e
            c, e = y3[b + lane], y3[b + LANES + lane]
            acc[6, lane] += p0 * c + q0 * e
            acc[7, lane] += p1 * c + q1 * e
    b = D // (2 * LANES) * 2 * LANES
    for i in range(D - b):  # the tail, one product at a time, round the lanes
        lane = i % LANES
        p0, p1 = x0[b + i], x1[b + i]
        acc[0, lane] += p0 * y0[b + i]
        acc[1, lane] += p1 * y0[b + i]
        acc[2, lane] += p0 * y1[b + i]
        acc[3, lane] += p1 * y1[b + i]
        acc[4, lane] += p0 * y2[b + i]
        acc[5, lane] += p1 * y2[b + i]
        acc[6, lane] += p0 * y3[b + i]
        acc[7, lane] += p1 * y3[b + i]
    for g in range(8):
        t = acc[g, 0]
        for lane in range(1, LANES):
            t += acc[g, lane]
        out[g] = t


@jit.kernel(cache=True, nogil=True)
def _band_costs_rows(x, y, xn, yn, centre, h, ja, jb, dots, out):  # pragma: no cover - compiled
    """Nodes of test rows ``ja, jb`` (``jb == ja``: one row): every reference row their
    bands reach, four at a time (the last group repeats its last row)."""
    n = y.shape[0]
    K = 2 * h + 1
    lo = max(0, min(centre[ja], centre[jb]) - h)
    hi = min(n, max(centre[ja], centre[jb]) + h + 1)
    for f0 in range(lo, hi, 4):
        f1, f2, f3 = min(f0 + 1, hi - 1), min(f0 + 2, hi - 1), min(f0 + 3, hi - 1)
        _dots_2x4(x[ja], x[jb], y[f0], y[f1], y[f2], y[f3], dots)
        for s in range(4):
            f = min(f0 + s, hi - 1)
            for r in range(2):
                j = ja if r == 0 else jb
                a = f - centre[j] + h
                if 0 <= a < K:
                    denom = xn[j] * yn[f]
                    if denom > 0:
                        # float32 rounding can push |cos| a hair past 1; keep costs in [0, 2]
                        cos = min(1.0, max(-1.0, np.float64(dots[s * 2 + r]) / denom))
                        out[j, a] = 1.0 - cos
                    else:
                        out[j, a] = ZERO_NORM_COST


@jit.kernel(cache=True, nogil=True)
def _band_costs_kernel(x, y, xn, yn, centre, h, out):  # pragma: no cover - compiled
    """``out[j, a] = 1 - cos(x_j, y_{centre_j + a - h})`` where that frame exists (the rest
    of ``out`` is left as it is); test rows two at a time when their bands overlap."""
    m = x.shape[0]
    dots = np.empty(8, dtype=x.dtype)
    j = 0
    while j < m:
        if j + 1 < m and abs(centre[j + 1] - centre[j]) <= 2 * h + 1:
            _band_costs_rows(x, y, xn, yn, centre, h, j, j + 1, dots, out)
            j += 2
        else:
            _band_costs_rows(x, y, xn, yn, centre, h, j, j, dots, out)
            j += 1


_COMPILED: dict = {}


def _compiled() -> dict | None:
    """The kernels compiled with numba on first use (:func:`aligner.jit.compile_module`: a
    command that never builds a band never imports numba); None without numba."""
    if not _COMPILED:
        if not jit.compile_module(__name__):
            return None
        _COMPILED.update(band=_band_costs_kernel)
    return _COMPILED


#: seconds per product of the numpy twin of the band kernel (measured 1.5-2.5 ns here)
TWIN_SECONDS_PER_PRODUCT = 2.5e-9


def load_kernel(dtype: type = np.float32) -> None:
    """Load :func:`band_cost`'s compiled kernel for ``dtype`` descriptors now: numba's
    import, its typing context and the cached machine code take ~0.5-1 s once per process,
    which the first band would otherwise pay (``placematch align`` does it on a thread while
    the frames are decoded). Same argument types as every call."""
    x = np.ones((2, 3), dtype=dtype)
    with jit.compiling():
        _band_costs(x, x, np.ones(2), np.ones(2), np.arange(2, dtype=np.int64), 1, np.empty((2, 3)), 2)


def _lane_dots(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``<x, y>`` over the last axis, ``x`` and ``y`` broadcast against each other, in the
    order of :data:`LANES` (the compiled kernels' numpy twin, bit for bit: float32 stays
    float32, no pairwise summation). Temporaries: the products, once."""
    D = x.shape[-1]
    prods = np.multiply(x, y)
    shape = prods.shape[:-1]
    prods = prods.reshape(-1, D)
    P = len(prods)
    q = D // (2 * LANES)
    b = q * 2 * LANES
    # each step's two products per lane, then the steps added in order: a reduction over an
    # axis that is not the innermost is numpy's plain loop (no pairwise summation), the
    # first step taken as it is, which is what 0 + it gives
    head = prods[:, :b].reshape(P, q, 2, LANES)
    acc = np.add(head[:, :, 0], head[:, :, 1]).sum(axis=1) if q else np.zeros((P, LANES), dtype=prods.dtype)
    for i in range(D - b):  # the tail, one product at a time, round the lanes
        acc[:, i % LANES] += prods[:, b + i]
    t = acc[:, 0].copy()
    for lane in range(1, LANES):
        t += acc[:, lane]
    return t.reshape(shape)


#: bytes of products per pass of the numpy twin of the band kernel (see _band_costs)
TWIN_BYTES = 3 << 19


def _row_norms(x: np.ndarray, name: str) -> np.ndarray:
    """Row norms (float64), and the finite check of :func:`check_descriptors` on the way:
    a NaN or inf reaches its row's sum, so only a non-finite norm costs the exact check
    (one pass over the descriptors instead of two). einsum: no ``(n, D)`` temporary."""
    sq = np.einsum("ij,ij->i", x, x)
    if not np.isfinite(sq).all():
        check_descriptors(x, name)  # names the bad value; passes if the squares overflowed
        sq = np.einsum("ij,ij->i", x, x, dtype=np.float64)
    return np.sqrt(sq.astype(np.float64))


def _band_costs(x: np.ndarray, y: np.ndarray, xn: np.ndarray, yn: np.ndarray, centre: np.ndarray, h: int,
                out: np.ndarray, block: int) -> None:
    """Fill ``out[j, a]`` with ``1 - cos(x_j, y_{centre_j + a - h})`` where that frame exists.

    ``xn``, ``yn``: the rows' norms (float64; 0 gives :data:`ZERO_NORM_COST`). Compiled
    when numba is there; else the same sums in numpy, ``block`` test rows at a time
    (memory of the temporaries only). Bit for bit the same either way.
    """
    m, n, K = len(x), len(y), 2 * h + 1
    kern = _compiled() if jit.wanted(m * K * x.shape[1] * TWIN_SECONDS_PER_PRODUCT) else None
    if kern is not None:
        kern["band"](x, y, xn, yn, centre, int(h), out)
        return
    with jit.renting():
        _band_costs_twin(x, y, xn, yn, centre, h, out, block)


def _band_costs_twin(x: np.ndarray, y: np.ndarray, xn: np.ndarray, yn: np.ndarray, centre: np.ndarray, h: int,
                     out: np.ndarray, block: int) -> None:
    m, n, K = len(x), len(y), 2 * h + 1
    offs = np.arange(K) - h
    # the twin's temporaries (gathered rows, products) kept to ~1.5 MB: in cache, numpy's
    # passes over them run ~2x faster than over the 20 MB of 64 rows at D = 5000
    block = max(1, min(block, TWIN_BYTES // (K * x.shape[1] * x.itemsize)))
    for j0 in range(0, m, block):
        frames = centre[j0 : j0 + block, None] + offs[None, :]
        inside = (frames >= 0) & (frames < n)
        if not inside.any():
            continue
        ff = np.clip(frames, 0, n - 1)  # the rows' whole bands (outside frames dropped below)
        # the test rows broadcast against their bands: one gathered copy (the band), not two
        dots = _lane_dots(x[j0 : j0 + block, None, :], y[ff]).astype(np.float64)
        denom = xn[j0 : j0 + block, None] * yn[ff]
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.minimum(1.0, np.maximum(-1.0, dots / np.where(denom > 0, denom, 1.0)))
        block_out = out[j0 : j0 + block]
        block_out[inside] = np.where(denom > 0, 1.0 - cos, ZERO_NORM_COST)[inside]


#: The band's products are computed in tiles of fixed shapes, so that the value of a node
#: never depends on k_max, on the block size or on which other nodes are computed (BLAS
#: results for one element can change in the last bit with the shape of the product it
#: is part of). Test rows go in tiles of TILE_ROWS; each tile row ``i`` (test frames
#: ``[iT, iT + T)``) meets the reference in fixed segments of reference frames: a
#: centre ``[iT - TILE_REACH, iT + T + TILE_REACH)`` (all of the band for k_max <=
#: TILE_REACH) and, further out, side segments of TILE_SIDES frames on both sides, as many
#: as k_max needs. Shapes picked by scripts/bench_aligner.py's cost-volume table: small
#: tiles waste fewer products on a narrow band, large ones run BLAS faster. 24 x (24 + 2 * 8)
#: (k_max <= 8; 3.6x the band's products at k_max 5, against 4.4x with the former 32 x 48)
#: ran 11 % faster than 32 x 48 at k_max 5 and as fast at 20 and 50 (both in the cache loop
#: of :data:`CACHE_ROWS`); 16 x 32 as fast at k_max 5, 9 % slower at 50; 24 x 34 (a reach of
#: 5: all of the paper's k_max 5) 4 % faster at k_max 5, as OpenBLAS multiplies in column
#: steps of 8 (34 columns cost about what 40 do), but 1.8x slower at k_max 6-8 (a side
#: segment needed). More, narrower side segments (3 or 11 frames) cost more in BLAS calls
#: than they save in products.
TILE_ROWS = 24
TILE_REACH = 8
#: widths of the side segments, outwards (the last one repeats)
TILE_SIDES = (16, 32, 48)
#: test rows multiplied against every reference in turn while they are in cache (speed
#: only: with the references in the outer loop every reference re-read the whole test
#: sequence from memory; 7 % faster at k_max 5, 20 % at 20 and 50)
CACHE_ROWS = 96


def _segments(k_max: int) -> tuple[int, list[tuple[int, int]]]:
    """Reach ``L`` left of a tile row's first frame, and the segments as column ranges of ``[0, T + 2L)``."""
    T, L = TILE_ROWS, TILE_REACH
    sides = []
    while L < k_max:
        sides.append(TILE_SIDES[min(len(sides), len(TILE_SIDES) - 1)])
        L += sides[-1]
    left, c = [], L - TILE_REACH  # the left sides, from the outermost in
    for w in reversed(sides):
        left.append((L - TILE_REACH - c, L - TILE_REACH - c + w))
        c -= w
    centre = (L - TILE_REACH, L + T + TILE_REACH)
    right, c = [], centre[1]
    for w in sides:
        right.append((c, c + w))
        c += w
    return L, [*left, centre, *right]


def _tile_products(test: np.ndarray, ref: np.ndarray, t0: int, t1: int, L: int, segs: list[tuple[int, int]],
                   G: np.ndarray) -> None:
    """``G[i - t0, r, c] = <test_{iT + r}, ref_{iT - L + c}>`` for tile rows ``t0 <= i < t1``
    and the columns of ``segs``, where that test row and reference frame exist (the rest of
    ``G`` is left as it is).

    Tile rows that are full and whose segments all lie inside the reference go in one
    batched product per segment (strided views of the reference, no copies, written in
    place); the few at the ends take each segment's part inside the reference (a fixed
    shape too).
    """
    m, n, D = len(test), len(ref), test.shape[1]
    T = TILE_ROWS
    # tile rows that are full and whose window [iT - L, iT + T + L) lies inside the reference
    i_lo, i_hi = -(-L // T), min(m // T, (n - T - L) // T + 1)
    b0, b1 = max(t0, i_lo), min(t1, i_hi)
    if b0 < b1:
        A = test[b0 * T : b1 * T].reshape(b1 - b0, T, D)
        for c0, c1 in segs:
            R = np.lib.stride_tricks.as_strided(ref[b0 * T - L + c0 :], shape=(b1 - b0, c1 - c0, D),
                                                strides=(T * ref.strides[0], *ref.strides), writeable=False)
            np.matmul(A, R.transpose(0, 2, 1), out=G[b0 - t0 : b1 - t0, :, c0:c1])
    for i in [*range(t0, min(t1, b0)), *range(max(t0, b1), t1)]:
        rows = test[i * T : (i + 1) * T]
        f0 = i * T - L
        for c0, c1 in segs:  # a segment cut by an end of the reference: its part inside
            lo, hi = max(0, f0 + c0), min(n, f0 + c1)
            if lo < hi:
                G[i - t0, : len(rows), lo - f0 : hi - f0] = rows @ ref[lo:hi].T


def _band_dots(test: np.ndarray, refs: list[np.ndarray], k_max: int, block: int, out: np.ndarray) -> None:
    """``out[i, j, a] = <test_j, refs[i]_{j + a - k_max}>`` where that frame exists (the
    other entries are left unspecified).

    Fixed-shape tiles (see :data:`TILE_ROWS`): ``out[i, j, a]`` comes from the same product
    shape whatever ``k_max`` and ``block``, so it is the same to the last bit. Up to
    :data:`CACHE_ROWS` test rows (``block``, rounded to whole tile rows, if fewer) go against
    every reference in turn; row ``r`` of a tile reads its band off the tile's products as
    a strided view (columns ``r + L - k_max .. r + L + k_max``), no index arrays.
    """
    m = len(test)
    T = TILE_ROWS
    K = 2 * k_max + 1
    L, segs = _segments(k_max)
    tiles = -(-m // T)
    step = max(1, min(block, CACHE_ROWS) // T)
    G = np.zeros((min(step, tiles), T, T + 2 * L), dtype=test.dtype)  # G[i, r, c] = <test_{iT + r}, ref_{iT - L + c}>
    band = np.lib.stride_tricks.as_strided(G[:, :, L - k_max :], shape=(len(G), T, K),
                                           strides=(G.strides[0], G.strides[1] + G.strides[2], G.strides[2]),
                                           writeable=False)
    for t0 in range(0, tiles, step):
        t1 = min(tiles, t0 + step)
        j0, j1 = t0 * T, min(m, t1 * T)
        full = (j1 - j0) // T
        for i, ref in enumerate(refs):
            _tile_products(test, ref, t0, t1, L, segs, G)
            dst = out[i, j0:j1]
            dst[: full * T].reshape(full, T, K)[...] = band[:full]
            if full * T < j1 - j0:  # the last, partial tile
                dst[full * T :] = band[full, : j1 - j0 - full * T]


def cost_volume(
    test_desc: np.ndarray,
    ref_descs: Sequence[np.ndarray],
    k_max: int,
    *,
    block: int | None = None,
) -> np.ndarray:
    """The cost volume of eq. (1).

    Args:
        test_desc: ``(m, D)`` test descriptors.
        ref_descs: one ``(m_i, D)`` array per reference.
        k_max: largest shift, >= 0.
        block: test rows per pass (default 4096; memory of the temporaries only: the
            costs are the same for any block, k_max and band, see :func:`_band_dots`).

    Returns:
        ``(N, m, 2 k_max + 1)`` float64; ``C[i, j, k + k_max] = 1 - cos(test_j, ref_i[j + k])``,
        :data:`OUTSIDE_COST` where ``j + k`` is not a frame of reference ``i``,
        :data:`ZERO_NORM_COST` where either descriptor has zero norm.

    Raises:
        CostError: empty input, NaN/inf, zero-length or mismatched descriptors, k_max < 0.
    """
    test, refs, k_max = check_inputs(test_desc, ref_descs, k_max, finite=False)  # finite: by the norms
    if block is None:
        block = 4096
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
        raise CostError(f"block must be a positive integer, got {block!r}")
    dtype = np.float32 if all(a.dtype == np.float32 for a in [test, *refs]) else np.float64
    t = test.astype(dtype, copy=False)
    refs = [r.astype(dtype, copy=False) for r in refs]
    # every norm (and so every finite check) before the first product
    t_norm = _row_norms(t, "test")
    r_norms = [_row_norms(r, f"reference {i}") for i, r in enumerate(refs)]
    K = 2 * k_max + 1
    frames = np.arange(len(t))[:, None] + (np.arange(K) - k_max)[None, :]
    out = np.empty((len(refs), len(t), K), dtype=np.float64)
    _band_dots(t, refs, k_max, int(block), out)
    # Normalise after the product, on the band only (cheaper than normalising rows), in
    # place; the entries outside a reference hold no product and are overwritten last.
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        for i, r in enumerate(refs):
            o = out[i]
            denom = t_norm[:, None] * r_norms[i][np.clip(frames, 0, len(r) - 1)]
            zero = denom == 0  # norms are >= 0: no direction, cosine taken as 0
            denom[zero] = 1.0
            np.divide(o, denom, out=o)
            # float32 rounding can push |cos| a hair past 1; keep costs inside [0, 2].
            np.clip(o, -1.0, 1.0, out=o)
            np.subtract(1.0, o, out=o)
            o[zero] = ZERO_NORM_COST
            o[(frames < 0) | (frames >= len(r))] = OUTSIDE_COST
    return out


def inside_mask(m: int, ref_lengths: Sequence[int], k_max: int) -> np.ndarray:
    """``(N, m, K)`` bool: True where frame ``j + k`` exists in reference ``i``."""
    frames = np.arange(m)[:, None] + (np.arange(2 * k_max + 1) - k_max)[None, :]
    lengths = np.asarray(list(ref_lengths), dtype=np.int64)[:, None, None]
    return (frames[None] >= 0) & (frames[None] < lengths)


def band_cost(test_unit: np.ndarray, ref_unit: np.ndarray, centre: np.ndarray, half_width: int, block: int = 64) -> np.ndarray:
    """``C[j, a] = 1 - cos(test_j, ref_{centre_j + a - half_width})`` on a band of any centres.

    The generalisation of the paper's window around the diagonal (``centre = j``) to a
    band around any path (see :mod:`aligner.windows`). Rows must already be unit length
    (zero rows allowed: their cosine is 0). :data:`OUTSIDE_COST` where the frame does not
    exist. The same kernel as :func:`cost_volume` (norms taken as 1), so a node's value
    depends on its two rows only, not on the band, its centres or ``block`` (test rows
    per pass without numba: memory of the temporaries only).
    """
    m, n = len(test_unit), len(ref_unit)
    centre = np.asarray(centre, dtype=np.int64)
    if centre.shape != (m,):
        raise CostError(f"band centre must have one entry per test frame ({m}), got shape {centre.shape}")
    h = check_k_max(half_width, "half_width")
    dtype = np.float32 if test_unit.dtype == np.float32 and ref_unit.dtype == np.float32 else np.float64
    out = np.full((m, 2 * h + 1), OUTSIDE_COST, dtype=np.float64)
    ones = np.ones(max(m, n))
    _band_costs(np.ascontiguousarray(test_unit, dtype=dtype), np.ascontiguousarray(ref_unit, dtype=dtype),
                ones[:m], ones[:n], centre, h, out, max(1, int(block)))
    return out
