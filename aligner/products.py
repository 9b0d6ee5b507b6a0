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


def cosines(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(m, n)`` cosines of :func:`quantise`'d rows ``a`` and ``b``, exact (see the module docstring)."""
    out = a @ b.T
    out *= UNSCALE
    return out
