"""The default formulation's costs: what the whole-matrix search of :mod:`aligner.global_dp` sums.

From descriptors to integer node costs, in four steps, each chosen by the model check of
``placematch suite`` (is the truth's energy the lowest?), not by accuracy on one dataset:

1. **Centred cosines.** Each sequence's mean descriptor is subtracted before the rows are
   made unit length: what every frame of a run shares (snow, night, the camera's side of
   the road) is the run's condition, not the place, and it otherwise dominates the cosine.
   The products are exact (:mod:`aligner.products`' single-precision scheme), so costs do
   not depend on BLAS, its kernel or its thread count.
2. **A per-frame background.** ``d = 1 - cos`` is turned into a robust z-score along the
   test frame's row of each reference: (d - median) / (1.4826 MAD). Nearly every frame of a
   row is *not* the place, so the row is the background a match must stand out of. Rows
   only, never columns: every path visits each test frame exactly once, so a row's offset
   cannot favour one path over another, while a column's can (z-scores along rows and
   columns made "hub" reference frames that a path stands on cheaper than the truth).
3. **Integers.** ``round(z * SCALE)`` as int32: every later sum is exact.
4. **Sequence costs.** A frame alone is ambiguous (cross-season 64x32: its nearest
   neighbour is right a third of the time); a stretch is not. Each node's cost is the mean
   cost along the best of :data:`SLOPES` straight lines through it over ``+-half`` test
   frames (SeqSLAM's sequence score, Milford & Wyeth 2012, made a node cost), so the search
   sums evidence of lines the data supports at every speed from standing still to 4x.
"""
from __future__ import annotations

from fractions import Fraction
from typing import Sequence

import numpy as np

from . import jit
from .products import products32, quantise32

HAVE_NUMBA = jit.available()
njit = jit.kernel
#: the line sums' rows run on every core when compiled (each row is its own: no order to
#: change a bit); numba's prange is put here when the kernels are compiled
prange = range

#: z-score units per cost unit
SCALE = 64
#: slopes of the sequence lines (reference frames per test frame), half speed to 4x. None
#: slower: a line that stands still (or nearly) on one reference frame sums that frame's
#: column, and a frame that resembles every frame (a "hub": dark, blurred, featureless) is
#: cheap in every row; with slopes 0 and 1/4 the tuning half's Gardens Point cases lost
#: 0.06 (0.815 -> 0.753 nearest-line accuracy on five pairs). Stops are still found: the
#: search may advance 0 frames, with node costs of the nearest slope.
SLOPES: tuple[Fraction, ...] = tuple(Fraction(x) for x in ("1/2", "3/4", "1", "3/2", "2", "3", "4"))
#: the lines run this many test frames either side of the node (tuning half, hidden cost
#: -1: 7 -> 0.873, 10 -> 0.901, 15 -> 0.934, 20 -> 0.938, 30 -> 0.937)
HALF_LENGTH = 20
#: columns sampled per row for its background (every row the same, deterministic)
BACKGROUND_SAMPLES = 512
#: costs are clipped to +-this many z units (beyond, a frame is no more "not the place")
Z_CLIP = 8.0


class SequenceCostError(ValueError):
    """Inputs the sequence costs cannot take; the message names them."""


def centred_unit(desc: np.ndarray, name: str = "descriptors", dtype: type = np.float64) -> np.ndarray:
    """Rows minus the sequence's mean, scaled to unit length (zero rows stay zero), as ``dtype``.

    Overflow-safe: the rows are divided by the largest magnitude first, so descriptors of
    any finite scale (1e20 included) give the same unit rows as the same rows scaled down.
    Made in blocks of rows: no float64 copy of the whole run is held.
    """
    x = np.asarray(desc)
    if x.ndim != 2 or 0 in x.shape:
        raise SequenceCostError(f"{name}: expected a non-empty (n, D) array, got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.number) or not np.isfinite(x).all():
        raise SequenceCostError(f"{name}: descriptors hold NaN or infinite values" if np.issubdtype(x.dtype, np.number)
                                else f"{name}: descriptors must be numbers, got {x.dtype}")
    peak = float(np.abs(x).max())
    scale = 1.0 / peak if peak > 0 else 1.0
    blocks = range(0, len(x), CENTRE_BLOCK)
    mean = np.zeros(x.shape[1])
    for j in blocks:
        mean += (np.asarray(x[j:j + CENTRE_BLOCK], dtype=np.float64) * scale).sum(axis=0)
    mean /= len(x)
    out = np.empty(x.shape, dtype)
    for j in blocks:
        b = np.asarray(x[j:j + CENTRE_BLOCK], dtype=np.float64) * scale - mean
        norm = np.linalg.norm(b, axis=1, keepdims=True)
        out[j:j + CENTRE_BLOCK] = np.divide(b, norm, out=np.zeros_like(b), where=norm > 1e-12)
    return out


#: rows per block of :func:`centred_unit`
CENTRE_BLOCK = 1024


def background_columns(n: int, samples: int = BACKGROUND_SAMPLES) -> np.ndarray:
    """The columns of a row of ``n`` sampled for its background (evenly spaced, every row the same)."""
    return np.unique(np.linspace(0, n - 1, min(n, samples)).round().astype(np.int64))


def row_background(d: np.ndarray, samples: int = BACKGROUND_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """Per row of ``d`` the median and the robust spread (1.4826 MAD) of an evenly spaced
    sample of its columns."""
    sub = d[:, background_columns(d.shape[1], samples)]
    med = np.median(sub, axis=1)
    mad = np.median(np.abs(sub - med[:, None]), axis=1) * 1.4826
    return med, np.maximum(mad, _spread_floor(mad))


def _spread_floor(mad: np.ndarray) -> float:
    # a row with no spread (a constant frame) says nothing: its costs become 0, the background
    return max(float(np.median(mad)) * 1e-3, 1e-9)


#: how node costs are normalised: "row" (the default, step 2), or for comparison in the
#: suite's model check "row+col" (z-scores of the row z-scores along columns) and
#: "polish" (an additive row and column background, one round of median polish)
NORMALISATIONS = ("row", "row+col", "polish")
#: test rows per block of products (the (m, n) matrices are never held whole)
ROW_BLOCK = 256


def _z_block(d: np.ndarray) -> np.ndarray:
    med, spread = row_background(d)
    return (d - med[:, None]) / spread[:, None]


def z_twin_seconds(m: int, n: int) -> float:
    return 4e-8 * m * n


@njit(cache=True, nogil=True, parallel=True)
def _background_kernel(prod, cols, unscale, med, mad):  # pragma: no cover - compiled
    k = len(cols)
    for j in prange(prod.shape[0]):
        pj = prod[j]
        sub = np.empty(k)
        for c in range(k):
            sub[c] = 1.0 - np.float64(pj[cols[c]]) * unscale
        # (medians are order statistics: numba's selection and numpy's give the same value,
        # and both take the two middle values' (a + b) / 2 for an even count)
        mj = np.median(sub)
        for c in range(k):
            sub[c] = abs(sub[c] - mj)
        med[j] = mj
        mad[j] = np.median(sub) * 1.4826


@njit(cache=True, nogil=True, parallel=True)
def _z_kernel(prod, unscale, med, spread, clip, scale, out):  # pragma: no cover - compiled
    for j in prange(prod.shape[0]):
        mj, sj = med[j], spread[j]
        pj, oj = prod[j], out[j]  # rows indexed by the loop counter: vectorised
        for r in range(prod.shape[1]):
            z = ((1.0 - np.float64(pj[r]) * unscale) - mj) / sj
            z = min(max(z, -clip), clip)
            oj[r] = np.int32(np.rint(z * scale))


def _z_numpy(prod: np.ndarray, unscale: float, out: np.ndarray) -> None:
    d = 1.0 - prod.astype(np.float64) * unscale
    med, spread = row_background(d)
    z = (d - med[:, None]) / spread[:, None]
    np.clip(z, -Z_CLIP, Z_CLIP, out=z)
    out[...] = np.rint(z * SCALE)


def node_costs(test_unit: np.ndarray, ref_unit: np.ndarray, normalise: str = "row") -> np.ndarray:
    """``(m, n)`` int32: the quantised robust z-score of ``1 - cos`` along each test row
    (module docstring, steps 1-3), made a block of test rows at a time."""
    if normalise not in NORMALISATIONS:
        raise SequenceCostError(f"normalise must be one of {', '.join(NORMALISATIONS)}, got {normalise!r}")
    if np.shape(test_unit)[1:] != np.shape(ref_unit)[1:]:
        raise SequenceCostError(f"test and reference descriptors differ in length: {np.shape(test_unit)} and "
                                f"{np.shape(ref_unit)}")
    (a, Q), (b, _) = quantise32(test_unit, "test"), quantise32(ref_unit, "reference")
    unscale = 1.0 / (Q * Q)
    m, n = len(a), len(b)
    out = np.empty((m, n), np.int32)
    if normalise == "row":
        compiled = HAVE_NUMBA and jit.wanted(z_twin_seconds(m, n))
        if compiled:
            global prange
            from numba import prange

            jit.compile_module(__name__)
            cols = background_columns(n)
        for j in range(0, m, ROW_BLOCK):
            prod = products32(a[j:j + ROW_BLOCK], b)
            if compiled:
                med, mad = np.empty(len(prod)), np.empty(len(prod))
                _background_kernel(prod, cols, unscale, med, mad)
                _z_kernel(prod, unscale, med, np.maximum(mad, _spread_floor(mad)), Z_CLIP, float(SCALE),
                          out[j:j + ROW_BLOCK])
            else:
                with jit.renting():
                    _z_numpy(prod, unscale, out[j:j + ROW_BLOCK])
        return out
    d = 1.0 - products32(a, b).astype(np.float64) * unscale
    med, spread = row_background(d)
    if normalise == "row+col":
        z = _z_block(((d - med[:, None]) / spread[:, None]).T).T
    else:
        r1 = d - med[:, None]
        cm, _ = row_background(r1.T)
        z = _z_block(r1 - cm[None, :])
    np.clip(z, -Z_CLIP, Z_CLIP, out=z)
    out[...] = np.rint(z * SCALE)
    return out


def line_offsets(slopes: Sequence[Fraction], half: int) -> np.ndarray:
    """``(len(slopes), 2 half + 1)`` int64: the reference offset of each tap of each line,
    ``round(slope * t)`` with halves rounded up, in integers (no float rounding to differ)."""
    t = np.arange(-half, half + 1)
    out = np.empty((len(slopes), len(t)), np.int64)
    for v, s in enumerate(slopes):
        p, q = s.numerator, s.denominator
        out[v] = np.floor_divide(2 * p * t + q, 2 * q)
    return out


def filter_twin_seconds(m: int, n: int, taps: int) -> float:
    return 3e-9 * m * n * taps


@njit(cache=True, nogil=True)
def _edge_mean(P, p, d, j, r, m, n, half, min_taps):  # pragma: no cover - compiled
    """The rounded mean of one line's taps inside the matrix (-2**40 if too few), any node."""
    ta = max(-half, -j)
    tb = min(half, m - 1 - j)
    if p > 0:
        # r + round(p t / d) >= 0  and  <= n - 1, with round(x) = floor(x + 1/2)
        ta = max(ta, -((2 * d * r + d) // (2 * p)))
        tb = min(tb, (2 * d * (n - r) - d - 1) // (2 * p))
    c = tb - ta + 1
    if c < min_taps:
        return -(2**40)
    s = np.int64(0)
    for phase in range(d):
        t_first = ta + ((phase - ta) % d)
        if t_first > tb:
            continue
        t_last = tb - ((tb - phase) % d)
        s += P[j + t_last, r + (2 * p * t_last + d) // (2 * d)]
        j0, r0 = j + t_first - d, r + (2 * p * t_first + d) // (2 * d) - p
        if j0 >= 0 and r0 >= 0:
            s -= P[j0, r0]
    return (2 * s + c) // (2 * c)


@njit(cache=True, nogil=True, parallel=True)
def _interior_rows(P, ends, k, best, j_lo, j_hi, r_lo, r_hi, two_c, c_full):  # pragma: no cover - compiled
    # a row at a time, one phase's two prefix rows at a time: the inner loops run along
    # contiguous rows with fixed offsets, which the compiler vectorises
    # (slices first: indexing a row at a computed offset checks for negative indices, which
    # stops the vectorising; a slice indexed by its loop counter does not)
    w = r_hi - r_lo + 1
    for j in prange(j_lo, j_hi + 1):
        acc = np.zeros(w, P.dtype)
        for e in range(k):
            top = P[j + ends[e, 0]][r_lo + ends[e, 1]:r_lo + ends[e, 1] + w]
            for x in range(w):
                acc[x] += top[x]
            j0 = j + ends[e, 2]
            if j0 < 0:
                continue  # the line starts inside: nothing before it to subtract
            c0 = r_lo + ends[e, 3]
            x0 = max(0, -c0)  # columns before the first: their prefix is 0
            low = P[j0][c0 + x0:c0 + w]
            tail = acc[x0:]
            for x in range(w - x0):
                tail[x] -= low[x]
        row = best[j][r_lo:r_lo + w]
        for x in range(w):
            # the rounded mean floor((2 s + c) / 2 c) in float64: exact (both integers are
            # exact, the quotient is correctly rounded, and a non-integer one is >= 1 / 2c
            # from the next integer), and far cheaper than an integer division
            mean = np.floor((2.0 * acc[x] + c_full) / two_c)
            if mean < row[x]:
                row[x] = mean


@njit(cache=True, nogil=True, parallel=True)
def _edge_nodes(P, p, d, best, m, n, half, min_taps, j_lo, j_hi, r_lo, r_hi, interior):  # pragma: no cover - compiled
    for jj in prange(m):
        j = np.int64(jj)  # (a parallel loop's index may be unsigned: int64 arithmetic with it would be float)
        inner_row = interior and j_lo <= j <= j_hi
        for r in range(n):
            if inner_row and r_lo <= r <= r_hi:
                continue
            mean = _edge_mean(P, p, d, j, r, m, n, half, min_taps)
            if mean != -(2**40) and mean < best[j, r]:
                best[j, r] = mean


@njit(cache=True, nogil=True)
def _filter_kernel(q, pq, min_taps, half, P, best, out):  # pragma: no cover - compiled
    # (best holds rounded line means, |mean| <= Z_CLIP SCALE; its dtype's max = none yet)
    # Taps of a line of slope p/d whose t are one residue mod d lie on one lattice line of
    # direction (d, p) (offsets round(p t / d) step by exactly p per d rows), so their sum
    # is a difference of two prefix sums along it: O(d) per node and slope instead of
    # O(2 half + 1). Where a slope's line lies inside the matrix it has all 2 half + 1
    # taps (the vectorised rows); the nodes near the border take the general path. The
    # rounded mean is monotone in the sum, so the least of the rounded means is the
    # rounded least mean whichever way each was found. All sums are of integers: no
    # order changes a bit.
    m, n = q.shape
    V = pq.shape[0]
    c_full = 2 * half + 1
    none = np.iinfo(best.dtype).max
    j_lo, j_hi = half, m - 1 - half
    for j in range(m):
        for r in range(n):
            best[j, r] = none
    for v in range(V):
        p, d = pq[v, 0], pq[v, 1]
        # this slope's interior columns: every tap's column inside the matrix
        r_lo = max(0, -((-2 * p * half + d) // (2 * d)))
        r_hi = min(n - 1, n - 1 - (2 * p * half + d) // (2 * d))
        interior = c_full >= min_taps and j_lo <= j_hi and r_lo <= r_hi
        for j in range(m):
            qj, Pj = q[j], P[j]
            if j < d:
                for r in range(n):
                    Pj[r] = qj[r]
                continue
            prev = P[j - d][: max(n - p, 0)]
            for r in range(min(p, n)):
                Pj[r] = qj[r]
            qt, Pt = qj[p:], Pj[p:]
            for r in range(n - p):
                Pt[r] = qt[r] + prev[r]
        # the interior's line ends, relative to the node, per phase (constants of the slope)
        ends = np.zeros((d, 4), np.int64)
        k = 0
        for phase in range(d):
            t_first = -half + ((phase + half) % d)
            if t_first > half:
                continue
            t_last = half - ((half - phase) % d)
            ends[k, 0], ends[k, 1] = t_last, (2 * p * t_last + d) // (2 * d)
            ends[k, 2], ends[k, 3] = t_first - d, (2 * p * t_first + d) // (2 * d) - p
            k += 1
        if interior:
            _interior_rows(P, ends, k, best, j_lo, j_hi, r_lo, r_hi, 2.0 * c_full, c_full)
        _edge_nodes(P, p, d, best, m, n, half, min_taps, j_lo, j_hi, r_lo, r_hi, interior)
    for j in range(m):
        for r in range(n):
            b = best[j, r]
            out[j, r] = q[j, r] if b == none else b


def _filter_numpy(q: np.ndarray, offs: np.ndarray, min_taps: int, out: np.ndarray) -> None:
    m, n = q.shape
    V, T = offs.shape
    half = (T - 1) // 2
    best = np.full((m, n), 2**40, np.int64)
    found = np.zeros((m, n), bool)
    q64 = q.astype(np.int64)
    for v in range(V):
        s = np.zeros((m, n), np.int64)
        c = np.zeros((m, n), np.int64)
        for ti, t in enumerate(range(-half, half + 1)):
            dr = int(offs[v, ti])
            j0, j1 = max(0, -t), min(m, m - t)  # rows j whose tap j + t exists
            r0, r1 = max(0, -dr), min(n, n - dr)
            if j0 >= j1 or r0 >= r1:
                continue
            s[j0:j1, r0:r1] += q64[j0 + t:j1 + t, r0 + dr:r1 + dr]
            c[j0:j1, r0:r1] += 1
        ok = c >= min_taps
        mean = np.floor_divide(2 * s + c, 2 * np.maximum(c, 1))
        take = ok & (~found | (mean < best))
        best = np.where(take, mean, best)
        found |= ok
    out[...] = np.where(found, best, q)


def sequence_filter(q: np.ndarray, slopes: Sequence[Fraction] = SLOPES, half: int = HALF_LENGTH,
                    in_place: bool = False) -> np.ndarray:
    """``(m, n)`` int32 node costs -> the mean along the cheapest line through each node
    (module docstring, step 4). Lines with fewer than ``half + 1`` taps inside the matrix
    are not taken; a node with none keeps its own cost. ``in_place``: write the result over
    ``q`` (an int32 C array), which each node's cost is last read by its own result."""
    if not (in_place and isinstance(q, np.ndarray) and q.dtype == np.int32 and q.flags.c_contiguous):
        in_place = False
    q = np.ascontiguousarray(q, dtype=np.int32)
    if q.ndim != 2 or 0 in q.shape:
        raise SequenceCostError(f"costs must be a non-empty (m, n) array, got shape {q.shape}")
    if half < 0:
        raise SequenceCostError(f"the half length of the lines must be >= 0, got {half}")
    offs = line_offsets(slopes, half)
    out = q if in_place else np.empty_like(q)
    min_taps = min(half + 1, q.shape[0])
    if HAVE_NUMBA and jit.wanted(filter_twin_seconds(*q.shape, offs.size)):
        global prange
        from numba import prange

        jit.compile_module(__name__)
        pq = np.array([(s.numerator, s.denominator) for s in slopes], dtype=np.int64).reshape(-1, 2)
        # prefix sums stay far inside int32 while the costs do (|z| <= Z_CLIP)
        peak = int(np.abs(q).max(initial=0))
        wide = np.int64 if peak * q.shape[0] >= 2**31 else np.int32
        # a line's rounded mean, and the "none yet" mark 2**15 - 1, fit int16
        narrow = np.int16 if peak + 1 < 2**15 - 1 else np.int32
        _filter_kernel(q, pq, min_taps, half, np.empty(q.shape, wide), np.empty(q.shape, narrow), out)
    else:
        with jit.renting():
            _filter_numpy(q, offs, min_taps, out)
    return out


__all__ = ["SCALE", "SLOPES", "HALF_LENGTH", "SequenceCostError", "centred_unit", "node_costs", "sequence_filter",
           "line_offsets", "row_background"]
