"""HOG descriptors (Dalal & Triggs 2005): the paper's, and a block-normalised one.

The paper (section III-A): "We use HOG as proposed in [33] (Dalal & Triggs). We use grid
cells of 30 x 30 pixels for a 960 x 540 image. The 50 bin histograms of gradients
calculated from each of the cells are concatenated in 1D feature vector". Three extractors:

- ``"hog-paper"`` (:class:`PaperHOG`): exactly that layout -- one 50-bin histogram per
  cell, concatenated, **no block normalisation**. What the paper leaves open is decided
  as Dalal & Triggs' defaults, since the paper cites them: centred ``[-1, 0, 1]``
  gradients with no smoothing (image borders replicated), *unsigned* orientation in
  ``[0, 180)`` degrees (the paper does not say; Dalal & Triggs found unsigned best), votes
  weighted by the gradient magnitude and split linearly between the two nearest
  orientation bins (circularly), each pixel voting only in its own cell (no spatial
  interpolation: the paper's cells are independent histograms, there are no blocks). No
  per-cell normalisation by default (``cell_norm=None``): the cosine cost (eq. 1) already
  removes the global scale, and the paper names none; ``cell_norm="l2"`` is offered as an
  ablation. Numpy: every possible gradient's votes tabulated once, then two ``bincount``
  calls per chunk of frames.
- ``"hog-blocks"`` (:class:`BlockHOG`; alias ``"hog"``, the project's historical name and
  the default of ``align``, kept so existing configurations and caches keep working):
  OpenCV's ``HOGDescriptor`` with 9 unsigned bins, 2x2-cell blocks stepped by a whole
  block and L2-Hys block normalisation (OpenCV's defaults, Gaussian block window
  included). It is *not* the paper's descriptor: 9 bins instead of 50, and every
  2x2 group of cells is normalised together.
- ``"hog-blocks-skimage"`` (alias ``"hog-skimage"``): scikit-image's ``hog`` with the same
  cells, bins and blocks (slower; for comparison).

Cell size: the paper's 30 px at 960 px wide, scaled to the frame width when
``cell_size=None`` (10 px at 320 wide), so a frame always has ~32 x 18 cells; frames are
cropped (centred) to a whole number of cells (``hog-paper``) or blocks (``hog-blocks``).
``hog-paper``'s dimension is therefore ``cells_x * cells_y * 50`` (28,800 at 320 x 180).

Deviations from the source, per extractor (each class's ``source`` / ``deviation``;
:func:`aligner.descriptors.deviation_table` prints them all, docs/RESULTS.md shows it):

- hog-paper (the paper's section III-A, Dalal & Triggs): orientation range, gradient
  filter, vote interpolation and the absent normalisation are Dalal & Triggs' choices,
  which the paper does not state; grey input (Dalal & Triggs take the strongest colour
  channel's gradient); the cell size scales with the frame width.
- hog-blocks / hog (OpenCV's HOGDescriptor): none from OpenCV; from the paper: 9 bins and
  2x2-cell L2-Hys blocks instead of 50 unnormalised bins per cell.
- hog-blocks-skimage (scikit-image's hog): as hog-blocks; no Gaussian block window, so
  the values differ slightly from OpenCV's.
"""
from __future__ import annotations

import functools

import numpy as np

from . import register, register_alias
from .base import Extractor
from .. import lazy

cv2 = lazy.module("cv2")  # OpenCV's ~40 ms import only when a frame is decoded or described

#: frames per bincount in hog-paper: a few frames' histograms stay in cache (measured 1.7x faster than 32)
_CHUNK = 4


def hog_cell_size(width: int, cell_size: int | None) -> int:
    """The paper's 30 px at 960 px wide, scaled to ``width`` (at least 4 px)."""
    if cell_size is not None:
        if cell_size < 2:
            raise ValueError(f"HOG cell_size must be >= 2 pixels, got {cell_size}")
        return int(cell_size)
    return max(4, int(round(30 * width / 960)))


def _cropped(images: np.ndarray, multiple: int) -> np.ndarray:
    # A whole number of cells (blocks): crop the border, centred.
    h, w = images.shape[1:]
    H, W = (h // multiple) * multiple, (w // multiple) * multiple
    if H == 0 or W == 0:
        raise ValueError(f"frames of {w}x{h} px are smaller than one HOG cell/block of {multiple} px")
    y0, x0 = (h - H) // 2, (w - W) // 2
    return images[:, y0 : y0 + H, x0 : x0 + W]


#: a pixel's centred differences of uint8 grey values: integers in [-255, 255]
_G = 255


@functools.lru_cache(maxsize=4)
def _votes(nbins: int, signed: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The two orientation votes of every possible gradient, as flat tables indexed by
    ``(gy + 255) * 511 + (gx + 255)``: the low and high bin (int64) and their weights
    (float32, magnitude included).

    Of uint8 frames the gradients take only 511**2 values, so ``arctan2`` and the rest are
    computed once per value here rather than once per pixel (half of hog-paper's time
    was ``arctan2``); every entry is the float32 arithmetic the per-pixel code did, so the
    histograms are bit for bit the same.
    """
    g = np.arange(-_G, _G + 1, dtype=np.float32)
    gy, gx = (np.ascontiguousarray(a) for a in np.meshgrid(g, g, indexing="ij"))
    span = 360.0 if signed else 180.0
    mag = np.hypot(gx, gy)
    ang = np.degrees(np.arctan2(gy, gx)) % span
    pos = ang * (nbins / span) - 0.5  # bin centres at (b + 0.5) * span / nbins
    lo = np.floor(pos)
    w_hi = pos - lo
    lo = lo.astype(np.int64) % nbins
    hi = (lo + 1) % nbins
    tables = (lo.ravel(), hi.ravel(), (mag * (1.0 - w_hi)).ravel(), (mag * w_hi).ravel())
    for t in tables:
        t.flags.writeable = False  # shared by every call (lru_cache)
    return tables


def cell_histograms(images: np.ndarray, cell: int, nbins: int = 50, signed: bool = False) -> np.ndarray:
    """``(n, H, W)`` uint8 grey, ``H, W`` multiples of ``cell`` -> ``(n, H/cell, W/cell, nbins)`` float64.

    Magnitude-weighted orientation histograms of centred-difference gradients (borders
    replicated), each vote split linearly between the two nearest bin centres (circularly).
    """
    if images.dtype != np.uint8 or images.ndim != 3:
        raise ValueError(f"cell_histograms needs (n, H, W) uint8 frames, got {images.shape} {images.dtype}")
    n, h, w = images.shape
    cy, cx = h // cell, w // cell
    out = np.empty((n, cy * cx * nbins), dtype=np.float64)
    lo_of, hi_of, w_lo_of, w_hi_of = _votes(int(nbins), bool(signed))
    # the first bin of every pixel's cell, once for all frames
    cell_of = ((np.arange(h) // cell)[:, None] * cx + (np.arange(w) // cell)[None, :]).ravel() * nbins
    for s in range(0, n, _CHUNK):
        p = np.pad(images[s : s + _CHUNK].astype(np.int32), ((0, 0), (1, 1), (1, 1)), mode="edge")
        k = len(p)
        gx = p[:, 1:-1, 2:] - p[:, 1:-1, :-2]
        gy = p[:, 2:, 1:-1] - p[:, :-2, 1:-1]
        g = ((gy + _G) * (2 * _G + 1) + (gx + _G)).reshape(k, -1)
        base = np.arange(k)[:, None] * (cy * cx * nbins) + cell_of[None, :]
        size = k * cy * cx * nbins
        # two bincounts, summed: the order the votes are added in, hence the float64 bits
        hist = np.bincount((base + lo_of[g]).ravel(), w_lo_of[g].ravel(), size)
        hist += np.bincount((base + hi_of[g]).ravel(), w_hi_of[g].ravel(), size)
        out[s : s + k] = hist.reshape(k, -1)
    return out.reshape(n, cy, cx, nbins)


@register
class PaperHOG(Extractor):
    """The paper's HOG: 50-bin histograms of 30x30-px cells (at 960 wide), concatenated, no blocks."""

    name = "hog-paper"
    per_frame = True
    source = "the paper (III-A: 50-bin histograms of 30x30 px cells at 960x540, concatenated) after Dalal & Triggs 2005"
    deviation = ("unstated choices taken from Dalal & Triggs: unsigned 0-180 degrees, centred [-1, 0, 1] gradients, "
                 "votes split between the two nearest bins; no block or cell normalisation (as the paper says); "
                 "grey input; cell scaled to the frame width (10 px at 320)")
    default_conf = {"cell_size": None, "nbins": 50, "signed": False, "cell_norm": None}

    def __init__(self, conf=None) -> None:
        super().__init__(conf)
        if int(self.conf["nbins"]) < 2:
            raise ValueError(f"extractor 'hog-paper': nbins must be >= 2, got {self.conf['nbins']}")
        if self.conf["cell_norm"] not in (None, "l2"):
            raise ValueError(f"extractor 'hog-paper': cell_norm must be None or 'l2', got {self.conf['cell_norm']!r}")

    def _extract(self, images: np.ndarray) -> np.ndarray:
        cell = hog_cell_size(images.shape[2], self.conf["cell_size"])
        images = _cropped(images, cell)
        hist = cell_histograms(images, cell, int(self.conf["nbins"]), bool(self.conf["signed"]))
        if self.conf["cell_norm"] == "l2":
            norm = np.linalg.norm(hist, axis=-1, keepdims=True)
            hist = hist / np.maximum(norm, 1e-12)
        return hist.reshape(len(images), -1)


@register
class BlockHOG(Extractor):
    """OpenCV's ``HOGDescriptor``: 9 bins, 2x2-cell L2-Hys blocks (not the paper's layout)."""

    name = "hog-blocks"
    per_frame = True
    source = "OpenCV HOGDescriptor (Dalal & Triggs' block HOG)"
    deviation = ("not the paper's HOG: 9 bins, 2x2-cell blocks stepped by a block, L2-Hys block normalisation "
                 "(OpenCV's defaults); cell scaled as hog-paper")
    default_conf = {"cell_size": None, "block_cells": 2, "nbins": 9}

    def _extract(self, images: np.ndarray) -> np.ndarray:
        cell = hog_cell_size(images.shape[2], self.conf["cell_size"])
        bc = int(self.conf["block_cells"])
        block = cell * bc
        images = _cropped(images, block)
        h, w = images.shape[1:]
        hog = cv2.HOGDescriptor((w, h), (block, block), (block, block), (cell, cell), int(self.conf["nbins"]))
        return np.stack([hog.compute(np.ascontiguousarray(im)).ravel() for im in images])


@register
class SkimageHOG(Extractor):
    """scikit-image's ``hog`` with the same cells and blocks as ``hog-blocks`` (slower)."""

    name = "hog-blocks-skimage"
    source = "scikit-image feature.hog (Dalal & Triggs' block HOG)"
    deviation = "as hog-blocks; every second block kept to step by a block; no Gaussian block window"
    default_conf = {"cell_size": None, "block_cells": 2, "nbins": 9}

    def _extract(self, images: np.ndarray) -> np.ndarray:
        # Imported here: scikit-image takes ~0.5 s to import and only this extractor needs it.
        from skimage.feature import hog as _sk_hog

        cell = hog_cell_size(images.shape[2], self.conf["cell_size"])
        bc = int(self.conf["block_cells"])
        images = _cropped(images, cell * bc)
        # skimage's blocks step by one cell; keep every bc-th block to match OpenCV's stride.
        out = []
        for im in images:
            f = _sk_hog(
                im,
                orientations=int(self.conf["nbins"]),
                pixels_per_cell=(cell, cell),
                cells_per_block=(bc, bc),
                block_norm="L2-Hys",
                feature_vector=False,
            )
            out.append(f[::bc, ::bc].ravel())
        return np.stack(out)


# the project's historical names: every configuration, cache key and test that says "hog"
# keeps meaning the block-normalised OpenCV descriptor it always meant
register_alias("hog", "hog-blocks")
register_alias("hog-skimage", "hog-blocks-skimage")
