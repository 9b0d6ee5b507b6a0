"""SeqSLAM's image description: tiny patch-normalised grey thumbnails (OpenSeqSLAM defaults).

OpenSeqSLAM (Suenderhauf et al. 2013) shrinks every frame to 64x32 pixels and normalises
each 8x8 patch to zero mean and unit standard deviation, storing ``127 + round(z)`` in a
uint8 image ("normalization.mode = 1"). The rounding is OpenSeqSLAM's and is kept by
default (``quantise=True``); ``quantise=False`` keeps the continuous ``127 + z``.
The thumbnails are compared by the mean absolute difference (the SAD matrix), so the
descriptor is the flattened thumbnail itself (2048 values).
"""
from __future__ import annotations

import numpy as np

from . import register
from .base import Extractor
from .. import lazy

cv2 = lazy.module("cv2")  # OpenCV's ~40 ms import only when a frame is decoded or described


def patch_normalise(images: np.ndarray, patch: int, quantise: bool = True) -> np.ndarray:
    """``(n, H, W)`` -> float ``127 + z`` per ``patch x patch`` block (``H, W`` multiples of ``patch``).

    ``z`` uses the sample standard deviation (MATLAB's ``std``); a flat patch gets ``z = 0``.
    """
    n, h, w = images.shape
    if h % patch or w % patch:
        raise ValueError(f"thumbnail of {w}x{h} px is not a whole number of {patch}x{patch} patches")
    x = images.astype(np.float64).reshape(n, h // patch, patch, w // patch, patch)
    mean = x.mean(axis=(2, 4), keepdims=True)
    std = x.std(axis=(2, 4), ddof=1, keepdims=True)
    z = np.divide(x - mean, std, out=np.zeros_like(x), where=std > 0)
    if quantise:
        z = np.round(z)
    return (127.0 + z).reshape(n, h, w)


@register
class SeqSLAMThumbnail(Extractor):
    """64x32 grey thumbnail, 8x8 patch normalisation, flattened (OpenSeqSLAM's preprocessing)."""

    name = "seqslam"
    source = "OpenSeqSLAM (Suenderhauf et al. 2013): 64x32 grey thumbnail, 8x8 patch normalisation, 127 + round(z)"
    deviation = "resized with OpenCV INTER_AREA instead of MATLAB's anti-aliased bicubic imresize"
    default_conf = {"size": (64, 32), "patch": 8, "quantise": True}

    def _extract(self, images: np.ndarray) -> np.ndarray:
        w, h = (int(v) for v in self.conf["size"])
        patch = int(self.conf["patch"])
        if w <= 0 or h <= 0 or patch <= 0:
            raise ValueError(f"extractor 'seqslam': size {self.conf['size']} and patch {patch} must be positive")
        # INTER_AREA averages like MATLAB's anti-aliased imresize does when shrinking
        small = np.stack([cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA) for im in images])
        return patch_normalise(small, patch, bool(self.conf["quantise"])).reshape(len(images), -1)
