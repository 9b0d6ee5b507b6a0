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
  multiplies in float32 BLAS tiles of fixed shapes along the diagonal (:func:`_band_dots`);
  its last bits can still differ between machines and BLAS thread counts;
- :func:`band_cost` (a band of any centres: the default velocity path) takes
  :mod:`aligner.products`' exact cosines (BLAS on rounded rows, where no order of the
  sums can change a bit): the same on every machine, and the same as the whole matrix
  of the velocity path's coarse pass.

The two give the same costs within ~1e-6 (4e-6 at worst), not the same bits. Why the paper's volume is not
exact as well: its float64 products would cost about twice the float32 tiles' time
(``scripts/bench_aligner.py`` holds the tiles to the float32 sgemm bound). Products and sums run in float32 when
the descriptors are float32 (HOG is), which changes costs by ~1e-7; the volume is returned
as float64.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from .products import check_unit, cosines, rounded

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
def _row_norms(x: np.ndarray, name: str) -> np.ndarray:
    """Row norms (float64), and the finite check of :func:`check_descriptors` on the way:
    a NaN or inf reaches its row's sum, so only a non-finite norm costs the exact check
    (one pass over the descriptors instead of two). einsum: no ``(n, D)`` temporary."""
    sq = np.einsum("ij,ij->i", x, x)
    if not np.isfinite(sq).all():
        check_descriptors(x, name)  # names the bad value; passes if the squares overflowed
        sq = np.einsum("ij,ij->i", x, x, dtype=np.float64)
    return np.sqrt(sq.astype(np.float64))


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


#: reference rows rounded at a time by band_cost (memory only: the sums are exact)
ROUNDED_CHUNK = 256


def band_from_cosines(cos: np.ndarray, first: int, centre: np.ndarray, half_width: int, n: int,
                      out: np.ndarray | None = None) -> np.ndarray:
    """Fill ``out[j, a]`` with ``1 - cos[j, f - first]``, ``f = centre[j] + a - half_width``,
    where frame ``f`` is one of the reference's ``n`` (the rest of ``out`` is left as it is;
    a new ``out`` holds :data:`OUTSIDE_COST` there), and return ``out``.

    ``cos``: cosines of the test rows against reference frames ``first, first + 1, ..``
    (every frame the rows' bands reach inside the reference)."""
    if out is None:
        out = np.full((len(centre), 2 * half_width + 1), OUTSIDE_COST)
    frames = centre[:, None] + (np.arange(2 * half_width + 1) - half_width)[None, :]
    rows, cols = np.nonzero((frames >= 0) & (frames < n))
    # rounding can push |cos| a hair past 1; keep costs inside [0, 2]
    out[rows, cols] = 1.0 - np.clip(cos[rows, frames[rows, cols] - first], -1.0, 1.0)
    return out


def band_cost(test_unit: np.ndarray, ref_unit: np.ndarray, centre: np.ndarray, half_width: int, block: int = 32) -> np.ndarray:
    """``C[j, a] = 1 - cos(test_j, ref_{centre_j + a - half_width})`` on a band of any centres.

    The generalisation of the paper's window around the diagonal (``centre = j``) to a
    band around any path (see :mod:`aligner.windows`). Rows must already be unit length
    (zero rows allowed: their cosine is 0). :data:`OUTSIDE_COST` where the frame does not
    exist. The cosines are :mod:`aligner.products`' exact ones, so a node's value is a
    function of its two rows only, the same bits whatever the band, its centres, ``block``
    (test rows per matrix product), BLAS or machine, and the same as the whole matrix's
    (:class:`aligner.windows.CoarseCosts` at stride 1).
    """
    m, n = len(test_unit), len(ref_unit)
    centre = np.asarray(centre, dtype=np.int64)
    if centre.shape != (m,):
        raise CostError(f"band centre must have one entry per test frame ({m}), got shape {centre.shape}")
    h = check_k_max(half_width, "half_width")
    block = max(1, int(block))
    out = np.full((m, 2 * h + 1), OUTSIDE_COST, dtype=np.float64)
    x, y = check_unit(test_unit, "test rows"), check_unit(ref_unit, "reference rows")
    # Rows are rounded as the blocks reach them, the reference in chunks kept while the
    # band may still need them (its centres mostly increase): memory of a band's worth of
    # rounded rows, not a float64 copy of both sequences (2 x 150 MB at 3600 x 5184, per
    # reference thread); any chunk or block gives the same exact sums.
    chunks: dict[int, np.ndarray] = {}
    for j0 in range(0, m, block):
        c = centre[j0 : j0 + block]
        # the reference frames these rows' bands reach: one product of test rows x frames
        lo, hi = max(0, int(c.min()) - h), min(n, int(c.max()) + h + 1)
        if lo >= hi:
            continue
        first, last = lo // ROUNDED_CHUNK, (hi - 1) // ROUNDED_CHUNK
        for done in [k for k in chunks if k < first]:
            del chunks[done]
        for k in range(first, last + 1):
            if k not in chunks:
                chunks[k] = rounded(y[k * ROUNDED_CHUNK : (k + 1) * ROUNDED_CHUNK])
        tq = rounded(x[j0 : j0 + block])
        # one product per chunk the span crosses (no copy of the rows to join them)
        parts = [cosines(tq, chunks[k][max(lo - k * ROUNDED_CHUNK, 0) : hi - k * ROUNDED_CHUNK])
                 for k in range(first, last + 1)]
        band_from_cosines(parts[0] if len(parts) == 1 else np.hstack(parts), lo, c, h, n, out[j0 : j0 + block])
    return out
