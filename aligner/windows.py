"""Automatic search windows (``k_max="auto"``): a coarse pass, then a band around its path.

The paper searches a fixed window ``|k| <= k_max`` around the *diagonal* ``f = j``. That
is right only when test and reference start at the same place and move at the same
speed: at double speed the true frame ``2 j`` leaves any fixed window after ``k_max``
frames, and a window wide enough for the whole reference costs ``m x m_i`` nodes.

Coarse to fine instead:

1. **Coarse pass** over the whole reference on subsampled frames: every ``stride``-th
   test and reference frame (``stride`` grows with the length, so the coarse problem
   stays about :data:`COARSE_FRAMES` on a side); the whole coarse cost matrix is computed
   and contrast-normalised along rows *and* columns (robust z-scores, :class:`CoarseCosts`;
   their statistics also normalise the fine band). The coarse path is then the velocity
   prior's chain over the whole reference (:mod:`aligner.velocity_align`: each coarse
   test step advances the reference 0..:data:`COARSE_STEP` coarse frames, free start and
   end); it only has to get within a few blocks of the truth.
2. **Band**: the coarse path, interpolated to every test frame, is the centre ``c_j`` of
   a band of ``2 half_width + 1`` reference frames; the fine network lives in the band
   (node ``(j, a)`` = reference frame ``c_j + a - half_width``). No reference frame is ever
   out of reach of the coarse pass, and the fine cost grows with the band, not with
   the reference.

Everything here is a pure function of the descriptors: deterministic, no tuning.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .products import cosines, quantise
from .velocity import OUTSIDE_Z, median

#: the coarse problem is about this many frames on its longer side
COARSE_FRAMES = 400
#: largest advance of the reference per coarse test step (coarse frames): speed ratios to
#: about 4 plus room for a skipped stretch
COARSE_STEP = 8
#: fewer test rows than this: no column statistics (see :func:`coarse_costs`)
MIN_COLUMN_ROWS = 10
#: smallest half-width of the band (reference frames)
MIN_HALF_WIDTH = 10


class WindowError(ValueError):
    """Inputs a search window cannot be made for; the message names them."""


@dataclass(frozen=True)
class Band:
    """The search band of one reference.

    Attributes:
        centre: ``(m,)`` int, reference frame at the band's middle for every test frame
            (monotone non-decreasing for a forward reference).
        half_width: the band covers ``centre[j] - half_width .. centre[j] + half_width``.
        stride: the coarse pass's block length (1 = no subsampling).
        coarse_path: ``(ceil(m / stride),)`` int, the coarse path (coarse reference blocks).
    """

    centre: np.ndarray
    half_width: int
    stride: int
    coarse_path: np.ndarray

    @property
    def levels(self) -> int:
        return 2 * self.half_width + 1

    def frames(self) -> np.ndarray:
        """``(m, levels)`` reference frame of every node."""
        return self.centre[:, None] + (np.arange(self.levels) - self.half_width)[None, :]


def unit_rows(x: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (float32); zero rows stay zero."""
    x = np.asarray(x, dtype=np.float32)
    n = np.sqrt(np.einsum("ij,ij->i", x, x))
    return x / np.where(n > 0, n, 1.0)[:, None]


def choose_stride(m: int, n: int, coarse_frames: int = COARSE_FRAMES) -> int:
    """Block length of the coarse pass: the longer sequence becomes ~``coarse_frames`` blocks."""
    return max(1, -(-max(m, n) // coarse_frames))


def _stats(c: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    med = median(c, axis)
    mad = median(np.abs(c - np.expand_dims(med, axis)), axis) * 1.4826
    return med, np.maximum(mad, 1e-6 + 1e-3 * np.abs(med))


@dataclass(frozen=True)
class CoarseCosts:
    """The whole (subsampled) cost matrix of one test/reference pair, contrast-normalised.

    Attributes:
        stride: block length; coarse test row ``J`` is test frame ``J*stride + stride//2``
            (clipped), coarse column ``R`` reference frame ``R*stride + stride//2``.
        z: ``(M, Nc)`` robust z-score along the row plus along the column: how much better
            this pair is than the test frame's other candidates *and* than the reference
            frame's other candidates (a "hub" frame that looks like everything gains
            nothing). Measured on Gardens Point: row-only z lets a monotone path park on
            hub frames (whole-reference path 0.28 within +-2); row + column: 0.84-0.91.
        row_med, row_mad, col_med, col_mad: the statistics, reused for the fine band.
        cosine: ``(m, n)`` the pair's every cosine when ``stride`` is 1 (the fine band is
            then read from it: :mod:`aligner.products`' exact cosines, the same bits
            :func:`aligner.costs.band_cost` computes), else None.
    """

    stride: int
    z: np.ndarray
    row_med: np.ndarray
    row_mad: np.ndarray
    col_med: np.ndarray
    col_mad: np.ndarray
    cosine: np.ndarray | None = None

    def normalise(self, cost: np.ndarray, frames: np.ndarray, inside: np.ndarray) -> np.ndarray:
        """Fine band costs ``(m, K)`` on the coarse statistics of their row and column blocks."""
        m = cost.shape[0]
        J = np.minimum(np.arange(m) // self.stride, len(self.row_med) - 1)[:, None]
        R = np.clip(frames // self.stride, 0, len(self.col_med) - 1)
        z = (cost - self.row_med[J]) / self.row_mad[J] + (cost - self.col_med[R]) / self.col_mad[R]
        return np.where(inside, np.minimum(z, OUTSIDE_Z), OUTSIDE_Z)


def coarse_costs(test_unit: np.ndarray, ref_unit: np.ndarray, coarse_frames: int = COARSE_FRAMES) -> CoarseCosts:
    """The contrast-normalised coarse cost matrix of a pair (unit-length rows in)."""
    m, n = len(test_unit), len(ref_unit)
    if m == 0 or n == 0:
        raise WindowError(f"a coarse pass needs non-empty sequences, got {m} test and {n} reference frames")
    s = choose_stride(m, n, coarse_frames)
    ti = np.minimum(np.arange(0, m, s) + s // 2, m - 1)
    ri = np.minimum(np.arange(0, n, s) + s // 2, n - 1)
    # exact cosines: the same bits whatever BLAS and its thread count (aligner.products)
    cos = cosines(quantise(test_unit[ti], "test rows"), quantise(ref_unit[ri], "reference rows"))
    c = 1.0 - np.clip(cos, -1.0, 1.0)
    full = cos if s == 1 else None
    rm, rs = _stats(c, 1)
    if len(c) >= MIN_COLUMN_ROWS:
        cm, cs = _stats(c, 0)
    else:
        # A column of a few test frames has no statistics worth the name (one frame: a MAD
        # of 0): the row's z-score then counts twice, keeping the scale of the sum.
        cm, cs = rm.mean() * np.ones(c.shape[1]), np.full(c.shape[1], np.inf)
        c_row = (c - rm[:, None]) / rs[:, None]
        return CoarseCosts(s, 2.0 * c_row, rm, rs / 2.0, cm, cs, full)
    z = (c - rm[:, None]) / rs[:, None] + (c - cm[None, :]) / cs[None, :]
    return CoarseCosts(s, z, rm, rs, cm, cs, full)


def band_from_path(path: np.ndarray, stride: int, m: int, n: int, half_width: int | None = None) -> Band:
    """The fine band around a coarse path (coarse reference block per coarse test block)."""
    path = np.asarray(path, dtype=np.int64)
    mid_ref = np.minimum(path * stride + stride // 2, n - 1).astype(np.float64)
    mid_test = np.minimum(np.arange(len(path)) * stride + stride // 2, m - 1).astype(np.float64)
    centre = np.interp(np.arange(m), mid_test, mid_ref) if len(path) > 1 else np.full(m, mid_ref[0])
    centre = np.maximum.accumulate(np.clip(np.rint(centre), 0, n - 1).astype(np.int64))
    if half_width is None:
        half_width = max(MIN_HALF_WIDTH, 3 * stride)
    return Band(centre=centre, half_width=int(half_width), stride=int(stride), coarse_path=path)


def diagonal_band(m: int, k_max: int) -> Band:
    """The paper's fixed window: centre ``j``, half-width ``k_max``."""
    return Band(centre=np.arange(m, dtype=np.int64), half_width=int(k_max), stride=1, coarse_path=np.arange(m, dtype=np.int64))
