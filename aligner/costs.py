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

Only the band ``|f - j| <= k_max`` of the similarity matrix is ever used, so it is
computed in tiles along the diagonal, of fixed shapes (:func:`_band`): a node's cost is
then the same to the last bit whatever k_max or block size it is computed with.
Products run in float32 when the descriptors are float32 (HOG is), which changes costs
by ~1e-7 at most; the volume is returned as float64.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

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


def check_descriptors(desc: object, name: str) -> np.ndarray:
    """A ``(n, D)`` real, finite, non-empty descriptor array, or an error naming ``name``."""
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
    if np.issubdtype(arr.dtype, np.floating) and not np.isfinite(arr.sum()) and not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise CostError(f"{name}: descriptor of frame {bad[0]} has a non-finite value ({arr[bad[0], bad[1]]}) at {bad[1]}")
    return arr


def check_inputs(test_desc: object, ref_descs: Sequence[object], k_max: object) -> tuple[np.ndarray, list[np.ndarray], int]:
    """Validate everything :func:`cost_volume` takes, before any work."""
    test = check_descriptors(test_desc, "test")
    if isinstance(ref_descs, np.ndarray) and ref_descs.ndim == 2:
        raise CostError("references must be a list of (n_i, D) arrays, got one 2-D array (wrap it in a list)")
    refs = list(ref_descs)
    if not refs:
        raise CostError("references: no reference sequences given")
    refs = [check_descriptors(r, f"reference {i}") for i, r in enumerate(refs)]
    for i, r in enumerate(refs):
        if r.shape[1] != test.shape[1]:
            raise CostError(
                f"reference {i}: descriptor length {r.shape[1]} differs from the test's {test.shape[1]}"
            )
    return test, refs, check_k_max(k_max)


def _row_norms(x: np.ndarray) -> np.ndarray:
    # einsum avoids the (n, D) temporary that linalg.norm and a division would make.
    return np.sqrt(np.einsum("ij,ij->i", x, x).astype(np.float64))


#: The band's products are computed in tiles of fixed shapes, so that the value of a node
#: never depends on k_max, on the block size or on which other nodes are computed (BLAS
#: results for one element can change in the last bit with the shape of the product it
#: is part of). Test rows go in tiles of TILE_ROWS; each tile row ``i`` (test frames
#: ``[iT, iT + T)``) meets the reference in fixed segments of reference frames: a
#: centre ``[iT - TILE_REACH, iT + T + TILE_REACH)`` (all of the band for k_max <=
#: TILE_REACH) and, further out, side segments of TILE_SIDES frames on both sides, as many
#: as k_max needs. Shapes picked by scripts/bench_aligner.py's cost-volume table: small
#: tiles waste fewer products on a narrow band, large ones run BLAS faster.
TILE_ROWS = 32
TILE_REACH = 8
#: widths of the side segments, outwards (the last one repeats)
TILE_SIDES = (16, 32, 48)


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


def _band(test: np.ndarray, ref: np.ndarray, k_max: int, block: int) -> np.ndarray:
    """Raw dot products P[j, a] = <test_j, ref_{j + a - k_max}>, NaN outside the reference.

    Fixed-shape tiles (see :data:`TILE_ROWS`): ``P[j, a]`` comes from the same product
    shape whatever ``k_max`` and ``block``, so it is the same to the last bit. Tile rows
    whose segments all lie inside the reference go in one batched product per segment
    (strided views of the reference, no copies); the few at the ends take each segment's
    part inside the reference (a fixed shape too). ``block``: test rows per pass, rounded
    to whole tile rows (memory of the temporaries only).
    """
    m, n, D = len(test), len(ref), test.shape[1]
    T = TILE_ROWS
    K = 2 * k_max + 1
    L, segs = _segments(k_max)
    width = T + 2 * L
    tiles = -(-m // T)
    # tile rows that are full and whose window [iT - L, iT + T + L) lies inside the reference
    i_lo, i_hi = -(-L // T), min(m // T, (n - T - L) // T + 1)
    out = np.empty((m, K))
    step = max(1, block // T)
    offs = np.arange(K) - k_max
    for t0 in range(0, tiles, step):
        t1 = min(tiles, t0 + step)
        G = np.empty((t1 - t0, T, width), dtype=test.dtype)  # G[i, r, c] = <test_{iT + r}, ref_{iT - L + c}>
        b0, b1 = max(t0, i_lo), min(t1, i_hi)
        if b0 < b1:
            A = test[b0 * T : b1 * T].reshape(b1 - b0, T, D)
            for c0, c1 in segs:
                start = b0 * T - L + c0
                R = np.lib.stride_tricks.as_strided(ref[start:], shape=(b1 - b0, c1 - c0, D),
                                                    strides=(T * ref.strides[0], *ref.strides), writeable=False)
                G[b0 - t0 : b1 - t0, :, c0:c1] = np.matmul(A, R.transpose(0, 2, 1))
        for i in [*range(t0, min(t1, b0)), *range(max(t0, b1), t1)]:
            rows = test[i * T : (i + 1) * T]
            f0 = i * T - L
            for c0, c1 in segs:  # a segment cut by an end of the reference: its part inside
                lo, hi = max(0, f0 + c0), min(n, f0 + c1)
                if lo < hi:
                    G[i - t0, : len(rows), lo - f0 : hi - f0] = rows @ ref[lo:hi].T
        j = np.arange(t0 * T, min(m, t1 * T))[:, None]
        frames = j + offs[None, :]
        inside = (frames >= 0) & (frames < n)
        cols = np.clip(frames, 0, n - 1) - (j // T) * T + L
        vals = G[j // T - t0, j % T, np.clip(cols, 0, width - 1)]
        out[j[:, 0]] = np.where(inside, vals, np.nan)
    return out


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
            costs are the same for any block, k_max and band, see :func:`_band`).

    Returns:
        ``(N, m, 2 k_max + 1)`` float64; ``C[i, j, k + k_max] = 1 - cos(test_j, ref_i[j + k])``,
        :data:`OUTSIDE_COST` where ``j + k`` is not a frame of reference ``i``,
        :data:`ZERO_NORM_COST` where either descriptor has zero norm.

    Raises:
        CostError: empty input, NaN/inf, zero-length or mismatched descriptors, k_max < 0.
    """
    test, refs, k_max = check_inputs(test_desc, ref_descs, k_max)
    if block is None:
        block = 4096
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or block < 1:
        raise CostError(f"block must be a positive integer, got {block!r}")
    dtype = np.float32 if all(a.dtype == np.float32 for a in [test, *refs]) else np.float64
    t = test.astype(dtype, copy=False)
    t_norm = _row_norms(t)
    K = 2 * k_max + 1
    frames = np.arange(len(t))[:, None] + (np.arange(K) - k_max)[None, :]
    out = np.empty((len(refs), len(t), K), dtype=np.float64)
    for i, r in enumerate(refs):
        r = r.astype(dtype, copy=False)
        r_norm = _row_norms(r)
        dots = _band(t, r, k_max, int(block))
        # Normalise after the product, on the band only: cheaper than normalising rows.
        denom = t_norm[:, None] * r_norm[np.clip(frames, 0, len(r) - 1)]
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = np.where(denom > 0, dots / np.where(denom > 0, denom, 1.0), 0.0)
        # float32 rounding can push |cos| a hair past 1; keep costs inside [0, 2].
        cost = 1.0 - np.clip(cos, -1.0, 1.0)
        out[i] = np.where(np.isnan(dots), OUTSIDE_COST, cost)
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
    exist. One matrix product per block of test rows against the reference frames the
    block's band reaches.
    """
    m, n = len(test_unit), len(ref_unit)
    centre = np.asarray(centre, dtype=np.int64)
    if centre.shape != (m,):
        raise CostError(f"band centre must have one entry per test frame ({m}), got shape {centre.shape}")
    K = 2 * int(half_width) + 1
    offs = np.arange(K) - int(half_width)
    out = np.full((m, K), OUTSIDE_COST, dtype=np.float64)
    for j0 in range(0, m, block):
        j1 = min(m, j0 + block)
        frames = centre[j0:j1, None] + offs[None, :]
        f0, f1 = max(0, int(frames.min())), min(n, int(frames.max()) + 1)
        if f0 >= f1:
            continue
        dots = test_unit[j0:j1] @ ref_unit[f0:f1].T
        inside = (frames >= 0) & (frames < n)
        cols = np.clip(frames - f0, 0, f1 - f0 - 1)
        vals = np.take_along_axis(dots, cols, axis=1).astype(np.float64)
        out[j0:j1] = np.where(inside, 1.0 - np.clip(vals, -1.0, 1.0), OUTSIDE_COST)
    return out
