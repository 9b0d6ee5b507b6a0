"""HOG descriptors (Dalal & Triggs), as the paper uses them.

The paper uses 30x30-pixel cells on 960x540 frames; ``cell_size=None`` scales that cell
to the frame width (10 px at 320 wide), so a frame always has ~32 cells across.
Blocks of 2x2 cells are stepped by a whole block: every cell histogram appears once,
as in the paper's "histograms of the cells concatenated".
"""
from __future__ import annotations

import cv2
import numpy as np

from . import register
from .base import Extractor


def hog_cell_size(width: int, cell_size: int | None) -> int:
    """The paper's 30 px at 960 px wide, scaled to ``width`` (at least 4 px)."""
    if cell_size is not None:
        if cell_size < 2:
            raise ValueError(f"HOG cell_size must be >= 2 pixels, got {cell_size}")
        return int(cell_size)
    return max(4, int(round(30 * width / 960)))


def _cropped(images: np.ndarray, multiple: int) -> np.ndarray:
    # HOG wants the window to be a whole number of blocks; crop the border, centred.
    h, w = images.shape[1:]
    H, W = (h // multiple) * multiple, (w // multiple) * multiple
    if H == 0 or W == 0:
        raise ValueError(f"frames of {w}x{h} px are smaller than one HOG block of {multiple} px")
    y0, x0 = (h - H) // 2, (w - W) // 2
    return images[:, y0 : y0 + H, x0 : x0 + W]


@register
class HOG(Extractor):
    """OpenCV's ``HOGDescriptor`` (about 8x faster than scikit-image's ``hog``)."""

    name = "hog"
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
    """scikit-image's ``hog`` with the same cells and blocks (slower; for comparison)."""

    name = "hog-skimage"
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
