"""What ``align()`` is given: each input classified and checked before any work.

A folder of images, an :class:`~aligner.sequences.ImageSequence`, an image stack or a
list of frames are image inputs (loaded and described by :mod:`aligner.align`); a 2-D
float array is descriptors. :class:`AlignError` (re-exported by :mod:`aligner.align`)
names the input and what is wrong.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .costs import CostError, check_descriptors
from .sequences import ImageSequence, SequenceError, list_images


class AlignError(ValueError):
    """Bad input to :func:`align` / :func:`align_costs`; the message names it."""


@dataclass
class Input:
    """One validated input: either image frames (to describe) or descriptors."""

    kind: str  # "folder", "images" or "descriptors"
    name: str
    length: int
    value: Any
    names: tuple[str, ...] = ()


def classify(x: object, name: str) -> Input:
    """What ``x`` is (a folder, image frames or descriptors) and how long, checked before any
    work: an :class:`AlignError` naming ``name`` and what is wrong otherwise."""
    if isinstance(x, (str, Path)):
        try:
            paths = list_images(Path(x))
        except SequenceError as e:
            raise AlignError(f"{name}: {e}") from None
        return Input("folder", name, len(paths), Path(x), tuple(p.name for p in paths))
    if isinstance(x, ImageSequence):
        return Input("images", name, len(x), x, x.names)
    if isinstance(x, np.ndarray):
        if x.ndim == 2:
            if not np.issubdtype(x.dtype, np.floating):
                raise AlignError(
                    f"{name}: a 2-D array is taken as (frames, D) descriptors and must be float, got {x.dtype}"
                    " (images go as an (n, H, W) uint8 stack)"
                )
            try:
                d = check_descriptors(x, name)
            except CostError as e:
                raise AlignError(str(e)) from None
            return Input("descriptors", name, len(d), d)
        if x.ndim in (3, 4):
            if x.dtype != np.uint8:
                raise AlignError(f"{name}: an image stack must be uint8, got {x.dtype} with shape {x.shape}")
            if len(x) == 0:
                raise AlignError(f"{name}: the image stack is empty")
            if x.ndim == 4 and x.shape[3] not in (3, 4):
                raise AlignError(f"{name}: a 4-D image stack must be (n, H, W, 3|4), got {x.shape}")
            return Input("images", name, len(x), x)
        raise AlignError(f"{name}: expected a folder, (n, H, W) uint8 images or (n, D) float descriptors, got shape {x.shape}")
    if isinstance(x, (list, tuple)):
        if len(x) == 0:
            raise AlignError(f"{name}: the sequence is empty")
        return Input("images", name, len(x), list(x))
    raise AlignError(f"{name}: expected a folder path, an ImageSequence or an array, got {type(x).__name__}")


__all__ = ["AlignError", "Input", "classify"]
