"""ABLE-M's image description: one global binary descriptor per frame (Arroyo et al. 2015).

ABLE-M shrinks a frame to a small square patch and describes the whole patch with one
binary descriptor computed at its centre. Two LDB layouts (``layout``) and ORB:

- ``layout="openable"`` (default): LDB as OpenABLE runs it (read from its sources,
  ``src/OpenABLE.cpp`` and ``lib/ldb/Ldb.cpp``; re-implemented, not copied): the frame
  is resized to ``patch_size`` = 64 px square with ``INTER_LINEAR``, smoothed with a 7x7
  Gaussian (sigma 2, reflected border), and LDB's 60 px window is read around the centre
  keypoint ``(patch/2 + 1, patch/2 + 1)`` (reflect-101 padding beyond the patch, angle
  0). In that window the 2x2, 3x3, 4x4 and 5x5 grids have cells of ``60 // g - 1`` px
  starting at ``1 + c * (60 // g)``; for every pair of cells of one grid three bits
  compare their intensity sums, their (right - left) and their (bottom - top) half-cell
  differences, interleaved per pair, bit ``p`` stored as ``1 << (p % 8)`` of byte
  ``p // 8``. That is 1386 comparisons; OpenABLE's LDB is compiled with ``TRAINING``
  defined, which keeps ``selected_bits = 1384`` of them (173 bytes) chosen by
  ``rand()`` seeded with the clock (so two of them, different in every run). We keep the
  first 1384, deterministic. (Without ``TRAINING`` LDB would keep the 256 comparisons
  of its table learned on the Liberty set; OpenABLE as shipped does not, and that table
  is not reproduced here: :data:`OPENABLE_BITS` says what this layout gives.)
- ``layout="whole-patch"`` (this project's earlier ABLE-M, kept as an option): the
  same four grids spread over the whole ``INTER_AREA``-resized patch, no smoothing,
  comparisons of cell *means* grouped by kind, all 1386 bits.
- ``descriptor="orb"``: OpenCV's ORB at the centre keypoint of a 128x128 patch, as
  OpenABLE configures it (256 bits).

With ``illumination_invariant=True`` colour frames are first mapped to the one-channel
illumination-invariant image of Maddern et al. 2014 used by OpenABLE:
``0.5 + log G - alpha log B - (1 - alpha) log R`` (alpha = 0.47), which needs colour
input ``(n, H, W, 3)`` RGB uint8.

Rows are bit-packed uint8 (``binary = True``). Two distances: :func:`xor_byte_distance`
sums the XOR *byte values* as OpenABLE's ``hamming_matching`` does (a differing bit
weighs 1 to 128 by its position in its byte; ABLE-M's default), :func:`hamming` counts
differing *bits* (the textbook Hamming distance; nearest neighbour and the option).

Deviations from OpenABLE: the two dropped LDB bits are the last two instead of two random
ones; ORB's patch is resized with ``INTER_LINEAR`` as OpenABLE does only in the
``openable`` layout.
"""
from __future__ import annotations

from itertools import combinations

import numpy as np

from . import register
from .base import Extractor
from .. import lazy

cv2 = lazy.module("cv2")  # OpenCV's ~40 ms import only when a frame is decoded or described

LDB_GRIDS = (2, 3, 4, 5)
#: LDB's window in OpenABLE (``LDB(_bytes=32, _nlevels=3, _patchSize=60)``)
LDB_WINDOW = 60
#: bits OpenABLE's LDB keeps (``selected_bits`` with ``TRAINING`` defined) of its 1386 comparisons
OPENABLE_BITS = 1384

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


def xor_byte_distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(n, B)`` x ``(p, B)`` uint8 -> ``(n, p)`` sum of XOR byte values (OpenABLE's ``hamming_matching``).

    ``sum_bytes (a ^ b)`` equals ``sum_bits 2^(bit position) [a_bit != b_bit]``, which is one
    weighted matrix product on the unpacked bits (exact: every term is an integer < 2^53).
    """
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != np.uint8 or b.dtype != np.uint8 or a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(
            f"xor_byte_distance: descriptors must be (n, B) uint8 of one width, got {a.shape} {a.dtype} "
            f"and {b.shape} {b.dtype}"
        )
    w = np.tile(2.0 ** np.arange(8), a.shape[1])  # unpackbits(little): bit i of a byte weighs 2^i
    ua = np.unpackbits(a, axis=1, bitorder="little").astype(np.float64)
    ub = np.unpackbits(b, axis=1, bitorder="little").astype(np.float64)
    out = (ua @ w)[:, None] + (ub @ w)[None, :] - 2.0 * (ua * w) @ ub.T
    return np.rint(out).astype(np.int64)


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


def _ldb_cells(window: int, grid: int) -> np.ndarray:
    """Top-left corners (window coordinates) of one LDB grid's cells, as Ldb.cpp's ``computeCoordinates``."""
    step = window // grid
    return np.arange(-(window // 2) + 1, window // 2 - 2, step) + window // 2


def openable_ldb(patches: np.ndarray, window: int = LDB_WINDOW) -> np.ndarray:
    """``(n, S, S)`` uint8 resized frames -> ``(n, 1386)`` bool, OpenABLE's LDB comparisons in its order."""
    n, s, _ = patches.shape
    border = int(window // 2 * 1.415 + 1)
    c = s // 2 + 1  # OpenABLE's centre keypoint (integer division, then +1)
    x0 = c - window // 2
    wins = np.empty((n, window, window), dtype=np.int64)
    for i, im in enumerate(patches):
        # the blur sees reflected borders; pixels beyond the patch are the unblurred reflection,
        # as in Ldb.cpp, where the window reads the padded image around the blurred ROI
        padded = cv2.copyMakeBorder(im, border, border, border, border, cv2.BORDER_REFLECT_101)
        padded[border : border + s, border : border + s] = cv2.GaussianBlur(
            im, (7, 7), 2, sigmaY=2, borderType=cv2.BORDER_REFLECT_101)
        wins[i] = padded[border + x0 : border + x0 + window, border + x0 : border + x0 + window]
    ii = np.zeros((n, window + 1, window + 1), dtype=np.int64)
    ii[:, 1:, 1:] = wins.cumsum(1).cumsum(2)

    def box(y0, y1, x0_, x1):  # integer sum over [y0, y1) x [x0, x1), broadcast over cells
        return ii[:, y1, x1] - ii[:, y0, x1] - ii[:, y1, x0_] + ii[:, y0, x0_]

    bits = []
    for g in LDB_GRIDS:
        ws = window // g - 1
        o = _ldb_cells(window, g)
        ys, xs = np.meshgrid(o, o, indexing="ij")  # cell m = row * g + col
        ys, xs = ys.ravel(), xs.ravel()
        total = box(ys, ys + ws, xs, xs + ws)
        dx = total - 2 * box(ys, ys + ws, xs, xs + ws // 2)  # right half minus left half
        dy = total - 2 * box(ys, ys + ws // 2, xs, xs + ws)  # bottom half minus top half
        a, b = map(np.asarray, zip(*combinations(range(len(ys)), 2)))
        # per pair: intensity, dx, dy -- interleaved, as Ldb.cpp writes them
        bits.append(np.stack([f[:, a] > f[:, b] for f in (total, dx, dy)], axis=2).reshape(n, -1))
    return np.concatenate(bits, axis=1)


@register
class ABLEBinary(Extractor):
    """ABLE-M's global binary descriptor (LDB or ORB) of a 64x64 (ORB: 128x128) patch."""

    name = "able"
    binary = True
    source = "OpenABLE (Arroyo et al.): global LDB (or ORB) of the resized frame, src/OpenABLE.cpp + lib/ldb"
    deviation = ("layout='openable' (default): keeps the first 1384 of LDB's 1386 comparisons where OpenABLE drops "
                 "two chosen by a clock-seeded rand(); not the 256-bit learned selection of LDB's non-TRAINING build. "
                 "layout='whole-patch' (the earlier one): 1386 bits of cell means over the whole INTER_AREA patch, "
                 "no blur")
    default_conf = {"descriptor": "ldb", "layout": "openable", "patch_size": 64, "illumination_invariant": False,
                    "alpha": 0.47}

    def __init__(self, conf=None) -> None:
        super().__init__(conf)
        if self.conf["descriptor"] not in ("ldb", "orb"):
            raise ValueError(f"extractor 'able': descriptor must be 'ldb' or 'orb', got {self.conf['descriptor']!r}")
        if self.conf["layout"] not in ("openable", "whole-patch"):
            raise ValueError(
                f"extractor 'able': layout must be 'openable' or 'whole-patch', got {self.conf['layout']!r}")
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
        if self.conf["layout"] == "whole-patch":
            patches = np.stack([cv2.resize(im, (s, s), interpolation=cv2.INTER_AREA) for im in images])
            return np.packbits(ldb(patches), axis=1)
        patches = np.stack([cv2.resize(im, (s, s), interpolation=cv2.INTER_LINEAR) for im in images])
        return np.packbits(openable_ldb(patches)[:, :OPENABLE_BITS], axis=1, bitorder="little")

    def _orb(self, images: np.ndarray) -> np.ndarray:
        s = 128  # OpenABLE resizes to 128 px for ORB, whose 31 px pattern sits at the centre
        orb = cv2.ORB_create(500, 1.2, 8, 30, 0, 2, cv2.ORB_HARRIS_SCORE, 31)
        interp = cv2.INTER_LINEAR if self.conf["layout"] == "openable" else cv2.INTER_AREA
        out = []
        for im in images:
            patch = cv2.resize(im, (s, s), interpolation=interp)
            kps, d = orb.compute(patch, [cv2.KeyPoint(s / 2 + 1, s / 2 + 1, 1.0, 0.0)])
            if d is None or len(kps) != 1:  # pragma: no cover - the centre is always inside
                raise RuntimeError("ORB dropped the centre keypoint")
            out.append(d[0])
        return np.stack(out)
