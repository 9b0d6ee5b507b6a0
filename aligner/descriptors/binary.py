"""ABLE-M's image description: one global binary descriptor per frame (Arroyo et al. 2015).

ABLE-M shrinks a frame to a 64x64 patch and describes the whole patch with one binary
descriptor computed at its centre (OpenABLE's defaults: LDB, 64 px). Two descriptors are
offered:

- ``"ldb"`` (default): Local Difference Binary (Yang & Cheng 2012) over the whole patch:
  grids of 2x2, 3x3, 4x4 and 5x5 cells; for every pair of cells of one grid, three bits
  compare their mean intensity and their mean horizontal and vertical gradients. All
  1386 comparisons are kept (LDB's learned bit selection is not reproduced), so the
  descriptor is deterministic and needs no training.
- ``"orb"``: OpenCV's ORB at the centre keypoint of a 128x128 patch, as OpenABLE
  configures it (256 bits).

With ``illumination_invariant=True`` colour frames are first mapped to the one-channel
illumination-invariant image of Maddern et al. 2014 used by OpenABLE:
``0.5 + log G - alpha log B - (1 - alpha) log R`` (alpha = 0.47), which needs colour
input ``(n, H, W, 3)`` RGB uint8.

Rows are bit-packed uint8 (``binary = True``): compare them with :func:`hamming`, which
counts differing *bits* (OpenABLE's ``hamming_matching`` sums XOR byte values instead).
"""
from __future__ import annotations

from itertools import combinations

import cv2
import numpy as np

from . import register
from .base import Extractor

LDB_GRIDS = (2, 3, 4, 5)

# popcount of every byte value; used where numpy lacks bitwise_count (numpy < 2)
_POPCOUNT = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1).sum(axis=1).astype(np.uint8)


def popcount(x: np.ndarray) -> np.ndarray:
    """Number of set bits of every uint8 element."""
    x = np.asarray(x, dtype=np.uint8)
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(x)
    return _POPCOUNT[x]


def hamming(a: np.ndarray, b: np.ndarray, chunk: int = 256) -> np.ndarray:
    """``(n, B)`` x ``(p, B)`` bit-packed uint8 -> ``(n, p)`` int Hamming distances (bit counts)."""
    a = np.asarray(a)
    b = np.asarray(b)
    if a.dtype != np.uint8 or b.dtype != np.uint8 or a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(
            f"hamming: descriptors must be bit-packed (n, B) uint8 of one width, got {a.shape} {a.dtype} "
            f"and {b.shape} {b.dtype}"
        )
    out = np.empty((len(a), len(b)), dtype=np.int64)
    # chunks keep the (chunk, p, B) XOR block small
    for s in range(0, len(a), chunk):
        x = np.bitwise_xor(a[s : s + chunk, None, :], b[None, :, :])
        out[s : s + chunk] = popcount(x).sum(axis=2, dtype=np.int64)
    return out


def illumination_invariant(rgb: np.ndarray, alpha: float = 0.47) -> np.ndarray:
    """``(..., 3)`` RGB uint8 -> illumination-invariant grey uint8 (OpenABLE's conversion).

    A zero channel contributes 0 instead of ``log 0``; negative values become 1 (then white),
    as in OpenABLE.
    """
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.shape[-1] != 3:
        raise ValueError(f"illumination_invariant needs (..., 3) RGB uint8, got {rgb.shape} {rgb.dtype}")
    # a uint8 channel has 256 values: look its log up instead of computing it per pixel
    log = np.zeros(256, dtype=np.float32)
    log[1:] = np.log(np.arange(1, 256, dtype=np.float32) / 255.0)
    r, g, b = log[rgb[..., 0]], log[rgb[..., 1]], log[rgb[..., 2]]
    ii = 0.5 + g - np.float32(alpha) * b - np.float32(1.0 - alpha) * r
    ii = np.where(ii < 0, 1.0, ii)
    return np.clip(np.round(ii * 255.0), 0, 255).astype(np.uint8)


def _ldb_pairs() -> list[tuple[int, np.ndarray, np.ndarray]]:
    return [(g, *map(np.asarray, zip(*combinations(range(g * g), 2)))) for g in LDB_GRIDS]


def ldb(patches: np.ndarray) -> np.ndarray:
    """``(n, S, S)`` grey patches -> ``(n, bits)`` bool LDB comparisons over the whole patch."""
    n, h, w = patches.shape
    # integral image with a zero row/column: rectangle sums in four look-ups, all frames at once
    ii = np.zeros((n, h + 1, w + 1), dtype=np.float64)
    ii[:, 1:, 1:] = patches.astype(np.float64).cumsum(1).cumsum(2)

    def rect(y0, y1, x0, x1):  # mean over [y0, y1) x [x0, x1), broadcast over cells
        area = np.maximum((y1 - y0) * (x1 - x0), 1)
        return (ii[:, y1, x1] - ii[:, y0, x1] - ii[:, y1, x0] + ii[:, y0, x0]) / area

    bits = []
    for g, a, b in _ldb_pairs():
        ys = np.round(np.linspace(0, h, g + 1)).astype(int)
        xs = np.round(np.linspace(0, w, g + 1)).astype(int)
        y0, x0 = np.meshgrid(ys[:-1], xs[:-1], indexing="ij")
        y1, x1 = np.meshgrid(ys[1:], xs[1:], indexing="ij")
        y0, y1, x0, x1 = (v.ravel() for v in (y0, y1, x0, x1))
        ym, xm = (y0 + y1) // 2, (x0 + x1) // 2
        mean = rect(y0, y1, x0, x1)
        dx = rect(y0, y1, xm, x1) - rect(y0, y1, x0, xm)
        dy = rect(ym, y1, x0, x1) - rect(y0, ym, x0, x1)
        for f in (mean, dx, dy):
            bits.append(f[:, a] > f[:, b])
    return np.concatenate(bits, axis=1)


@register
class ABLEBinary(Extractor):
    """ABLE-M's global binary descriptor (LDB or ORB) of a 64x64 (ORB: 128x128) patch."""

    name = "able"
    binary = True
    default_conf = {"descriptor": "ldb", "patch_size": 64, "illumination_invariant": False, "alpha": 0.47}

    def __init__(self, conf=None) -> None:
        super().__init__(conf)
        if self.conf["descriptor"] not in ("ldb", "orb"):
            raise ValueError(f"extractor 'able': descriptor must be 'ldb' or 'orb', got {self.conf['descriptor']!r}")
        if not 0.0 <= float(self.conf["alpha"]) <= 1.0:
            raise ValueError(f"extractor 'able': alpha must be in [0, 1], got {self.conf['alpha']}")

    @property
    def needs_colour(self) -> bool:
        """Loaders should hand this extractor RGB frames (the invariant image needs them)."""
        return bool(self.conf["illumination_invariant"])

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """``(n, H, W)`` grey or ``(n, H, W, 3)`` RGB uint8 -> ``(n, B)`` bit-packed uint8."""
        images = np.asarray(images)
        colour = images.ndim == 4 and images.shape[-1] == 3 and images.dtype == np.uint8
        if self.conf["illumination_invariant"]:
            if not colour:
                raise ValueError(
                    "extractor 'able': illumination_invariant=True needs colour frames (n, H, W, 3) RGB uint8, "
                    f"got {images.shape} {images.dtype}"
                )
            images = illumination_invariant(images, float(self.conf["alpha"]))
        elif colour:
            images = np.stack([cv2.cvtColor(np.ascontiguousarray(im), cv2.COLOR_RGB2GRAY) for im in images])
        return super().__call__(images)

    def _extract(self, images: np.ndarray) -> np.ndarray:
        if self.conf["descriptor"] == "orb":
            return self._orb(images)
        s = int(self.conf["patch_size"])
        if s < 10:
            raise ValueError(f"extractor 'able': patch_size must be >= 10 px for a 5x5 LDB grid, got {s}")
        patches = np.stack([cv2.resize(im, (s, s), interpolation=cv2.INTER_AREA) for im in images])
        return np.packbits(ldb(patches), axis=1)

    def _orb(self, images: np.ndarray) -> np.ndarray:
        s = 128  # OpenABLE resizes to 128 px for ORB, whose 31 px pattern sits at the centre
        orb = cv2.ORB_create(500, 1.2, 8, 30, 0, 2, cv2.ORB_HARRIS_SCORE, 31)
        out = []
        for im in images:
            patch = cv2.resize(im, (s, s), interpolation=cv2.INTER_AREA)
            kps, d = orb.compute(patch, [cv2.KeyPoint(s / 2 + 1, s / 2 + 1, 1.0, 0.0)])
            if d is None or len(kps) != 1:  # pragma: no cover - the centre is always inside
                raise RuntimeError("ORB dropped the centre keypoint")
            out.append(d[0])
        return np.stack(out)
