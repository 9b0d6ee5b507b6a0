"""The one small interface every descriptor extractor implements."""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np


class Extractor:
    """Turns a stack of grayscale frames into one descriptor row per frame.

    Subclasses set ``name`` and ``default_conf`` and implement :meth:`_extract`;
    the user's conf is merged over ``default_conf`` (unknown keys are an error).
    """

    name: ClassVar[str] = ""
    default_conf: ClassVar[dict[str, Any]] = {}
    #: descriptor rows are bit-packed uint8 (compared by Hamming distance), not floats
    binary: ClassVar[bool] = False
    #: every row depends on its own frame only and the work releases the GIL (OpenCV,
    #: numpy), so a stack may be described in chunks on parallel threads with the same result
    per_frame: ClassVar[bool] = False
    #: what the extractor reproduces, and how it departs from it (the table of
    #: :func:`aligner.descriptors.deviation_table`, docs/RESULTS.md)
    source: ClassVar[str] = ""
    deviation: ClassVar[str] = ""

    def __init__(self, conf: dict[str, Any] | None = None) -> None:
        conf = dict(conf or {})
        unknown = set(conf) - set(self.default_conf)
        if unknown:
            raise ValueError(
                f"extractor {self.name!r}: unknown option(s) {sorted(unknown)}; "
                f"known: {sorted(self.default_conf)}"
            )
        self.conf = {**self.default_conf, **conf}

    def __call__(self, images: np.ndarray) -> np.ndarray:
        """``(n, H, W)`` uint8 -> ``(n, D)`` (float32, or uint8 bit-packed if ``binary``)."""
        images = np.asarray(images)
        if images.ndim == 2:
            images = images[None]
        if images.ndim != 3 or images.dtype != np.uint8:
            raise ValueError(
                f"extractor {self.name!r}: images must be (n, H, W) uint8, got {images.shape} {images.dtype}"
            )
        if len(images) == 0:
            raise ValueError(f"extractor {self.name!r}: no images given")
        out = self._extract(images)
        if not self.binary:
            out = np.asarray(out, dtype=np.float32)
        return out

    def _extract(self, images: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.conf})"
