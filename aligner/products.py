"""Dot products of unit rows that come out the same, bit for bit, on every machine.

A float32 matrix product's last bits depend on the order of its sums, and BLAS picks that
order by CPU, shape and thread count: on Gardens Point the default command's scores moved
in the 8th digit between ``OPENBLAS_NUM_THREADS=1`` and ``2`` (the same data, the same
seed). Results must not depend on the machine that made them, so the velocity path's
cosines are computed so that no order can change them:

- each component of a unit row is rounded to a multiple of ``2**-24`` (float32's own
  resolution just below 1) and kept as that integer, ``x * 2**24``, in float64;
- the dot product of two such rows is an integer of magnitude at most about ``2**48``
  (Cauchy-Schwarz: ``sum |x_i y_i| <= |x| |y| = 1``), and so is every partial sum of every
  order, far inside float64's exact integers (``2**53``): each addition is exact, so BLAS
  (any kernel, any thread count, FMA or not), a tile of any shape or a plain loop all give
  the one exact sum;
- scaled back by ``2**-48`` (exact: a power of two), it is the cosine to within ~1e-7
  typically, as close as float32's own product (the worst case, every rounding the same
  way, is ``sqrt(D) 2**-24``: 4e-6 at D = 4000).

The price is a float64 product instead of a float32 one (measured: a 200 x 200 product
at D = 5184 in 24 ms instead of 5-8 ms), and a float64 copy of the rows each product reads.

**Single precision, as exact** (:func:`quantise32`, :func:`products32`: what the default's
whole-matrix costs use). The same argument holds in float32, whose exact integers stop at
``2**24``: components rounded to multiples of ``1 / Q`` with ``Q`` just under ``2**12``
(:func:`scale32`) make every product and every partial sum an integer of magnitude at most
``|x| |y| Q**2 < 2**24``, so a float32 BLAS product is exact too, at half the memory and
about twice the speed of the float64 one. The cosines are then resolved to ``1 / Q**2``
per term, about ``1e-4`` on a typical cosine (the float64 scheme's ``1e-7``): far below the
spread of a row's background that the default's z-scores divide by (``1e-2``).
"""
from __future__ import annotations

import numpy as np

#: components are rounded to multiples of 1 / SCALE
SCALE = 2.0**24
#: a dot product of rounded rows, times this, is their cosine
UNSCALE = 2.0**-48
#: rows longer than this (relative to 1) are refused: their products could leave the exact
#: integers (a unit row's length is 1 within float32 rounding; the bound keeps 30x spare)
MAX_LENGTH = 1.0 + 2.0**-10


class ProductError(ValueError):
    """Rows whose products could not be exact; the message names them."""


def check_unit(unit: np.ndarray, name: str = "rows") -> np.ndarray:
    """``unit`` as an array, checked as :func:`quantise` needs it: 2-D floating-point rows,
    each of length at most :data:`MAX_LENGTH` (a NaN fails too). One pass, no copy.

    Raises:
        ProductError: naming ``name`` and what is wrong (the first bad row).
    """
    x = np.asarray(unit)
    if x.ndim != 2:
        raise ProductError(f"{name} must be a 2-D array of rows, got shape {x.shape}")
    if not np.issubdtype(x.dtype, np.floating):
        raise ProductError(f"{name} must be floating-point rows, got {x.dtype}")
    if x.size:
        sq = np.einsum("ij,ij->i", x, x)
        if not float(sq.max()) <= MAX_LENGTH**2:
            bad = int(np.argmax(~(sq <= MAX_LENGTH**2)))
            raise ProductError(f"{name} row {bad} has length {np.sqrt(float(sq[bad])):.6g}: "
                               "exact products need unit (or zero) rows")
    return x


def rounded(x: np.ndarray) -> np.ndarray:
    """Rows :func:`check_unit` passed as float64 integers ``rint(x * 2**24)``."""
    q = np.multiply(x, SCALE, dtype=np.float64)  # exact: a power of two; one pass into float64
    np.rint(q, out=q)
    return q


def quantise(unit: np.ndarray, name: str = "rows") -> np.ndarray:
    """``(n, D)`` unit (or zero) rows as float64 integers ``rint(x * 2**24)``.

    Raises:
        ProductError: not 2-D floating-point rows, or a row longer than :data:`MAX_LENGTH`
            (not unit rows) or not finite.
    """
    return rounded(check_unit(unit, name))


def scale32(dims: int) -> float:
    """``Q`` for rows of ``dims`` components: the largest integer such that two rounded rows
    of length up to :data:`MAX_LENGTH` have ``|x| |y| Q**2 < 2**24`` (rounding a component
    moves it by at most ``1 / (2 Q)``, so a rounded row's length is at most
    ``MAX_LENGTH + sqrt(dims) / (2 Q)``)."""
    return float(np.floor((2.0**12 - np.sqrt(max(int(dims), 1)) / 2) / MAX_LENGTH) - 1)


def quantise32(unit: np.ndarray, name: str = "rows") -> tuple[np.ndarray, float]:
    """``(n, D)`` unit (or zero) rows as float32 integers ``rint(x * Q)`` and ``Q``
    (:func:`scale32`), for :func:`products32`.

    Raises:
        ProductError: as :func:`quantise`.
    """
    x = check_unit(unit, name)
    Q = scale32(x.shape[1])
    q = np.multiply(x, np.float32(Q) if x.dtype == np.float32 else Q, dtype=np.float32)
    np.rint(q, out=q)
    return q, Q


def products32(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(m, n)`` float32 exact integer dot products of :func:`quantise32`'d rows (cosines
    times ``Q**2``); both must share ``Q`` (the same number of components)."""
    if a.dtype != np.float32 or b.dtype != np.float32 or a.shape[1] != b.shape[1]:
        raise ProductError(f"products32 needs float32 rows of one length, got {a.dtype} {a.shape} and {b.dtype} {b.shape}")
    return a @ b.T


def cosines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(m, n)`` cosines of :func:`quantise`'d rows ``a`` and ``b``, exact (see the module docstring)."""
    out = a @ b.T
    out *= UNSCALE
    return out
