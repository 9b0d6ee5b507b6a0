"""Bring your own descriptors: ``(m, D)`` float matrices from ``.npy`` files, one per run.

Learned descriptors (NetVLAD, CosPlace, MixVPR, AnyLoc, ...) are computed elsewhere and
saved with ``np.save("day_left.npy", desc)``: row ``k`` is frame ``k`` of the run, in the
natural order of its file names (the order ``placematch`` lists frames in). The aligner
and the descriptor-based baselines then use them instead of describing the frames; the
cost is ``1 - cos`` as for every float descriptor.

On the command line ``--features`` is given either once per run, in order (the test's
first, then each reference's), or once as a folder holding ``<run name>.npy`` per run.
Everything is checked before any work: a file that is missing, not a 2-D float array,
holds a non-finite value, has another row count than the run has frames, or a length
that differs between runs, is an error naming the file.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np


class FeaturesError(ValueError):
    """A descriptor file that cannot be used; the message names it and says why."""


def load_features(path: str | Path, frames: int | None = None, run: str | None = None) -> np.ndarray:
    """One run's ``(m, D)`` descriptors from a ``.npy`` file (memory-mapped), checked.

    Args:
        path: the file.
        frames: the run's frame count the row count must equal (``None``: not checked).
        run: the run's name, for messages.
    """
    path = Path(path)
    who = f"features {path}" + (f" (run {run})" if run else "")
    if not path.is_file():
        raise FeaturesError(f"{who} does not exist")
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, EOFError) as e:
        raise FeaturesError(f"{who} is not a readable .npy array: {e}") from None
    if not isinstance(arr, np.ndarray) or arr.ndim != 2:
        raise FeaturesError(f"{who} must be a 2-D (frames, D) array, got shape {getattr(arr, 'shape', None)}")
    if not np.issubdtype(arr.dtype, np.floating):
        raise FeaturesError(f"{who} must be float (frames, D) descriptors, got dtype {arr.dtype}")
    if 0 in arr.shape:
        raise FeaturesError(f"{who} is empty (shape {arr.shape})")
    if frames is not None and len(arr) != frames:
        raise FeaturesError(f"{who} has {len(arr)} rows but the run has {frames} frames (one row per frame, in order)")
    finite = np.isfinite(arr).all(axis=1)
    if not finite.all():
        raise FeaturesError(f"{who}: row {int(np.flatnonzero(~finite)[0])} has a non-finite value")
    return np.asarray(arr, dtype=np.float32)


def resolve_features(specs: Sequence[str | Path], runs: Sequence[tuple[str, int]]) -> list[np.ndarray]:
    """Descriptors for every run (``(name, frames)``, the test first) from ``--features`` values."""
    specs = [Path(s) for s in specs]
    if len(specs) == 1 and specs[0].is_dir():
        paths = [specs[0] / f"{name}.npy" for name, _ in runs]
    elif len(specs) == len(runs):
        paths = specs
    else:
        names = ", ".join(name for name, _ in runs)
        raise FeaturesError(
            f"--features: {len(specs)} file(s) for {len(runs)} runs ({names}); give one .npy per run "
            "(the test's first, then each reference's) or one folder holding <run name>.npy"
        )
    out = [load_features(p, n, name) for p, (name, n) in zip(paths, runs)]
    dims = {a.shape[1] for a in out}
    if len(dims) > 1:
        lens = ", ".join(f"{name}: {a.shape[1]}" for (name, _), a in zip(runs, out))
        raise FeaturesError(f"--features: descriptor lengths differ between runs ({lens})")
    return out


__all__ = ["FeaturesError", "load_features", "resolve_features"]
