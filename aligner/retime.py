"""Re-timed test runs: desynchronised sequences with exact truth, from a synchronised one.

A synchronised dataset (Gardens Point, Nordland: frame ``f`` is the same place in every
run) proves nothing about matching: the flat surface ``k = 0`` is its answer. Re-timing
the *test* run — keeping only some of its frames, repeating others — makes it move at
another speed than the references while the truth stays exact: test frame ``j`` shows
source frame ``index[j]``, so its true match in every reference is frame ``index[j]``.

Each variant is a function ``n -> index`` (an int array of source frames, each in
``[0, n)``); :data:`VARIANTS` names them. They are deterministic (no randomness at all),
so a suite built from them is the same everywhere.
"""
from __future__ import annotations

from typing import Callable

import numpy as np


class RetimeError(ValueError):
    """A variant that cannot be built for this length; the message names it."""


def double_speed(n: int) -> np.ndarray:
    """Every second frame: the test moves twice as fast."""
    return np.arange(0, n, 2)


def half_speed(n: int) -> np.ndarray:
    """Every frame twice: the test moves at half the speed."""
    return np.repeat(np.arange(n), 2)


def stop_and_go(n: int) -> np.ndarray:
    """Normal speed with stops (a frame held for a while) and skipped stretches.

    Per tenth of the run: drive a stretch, stop for a few frames, then jump ahead (a
    stretch the test never saw); the pattern scales with ``n``.
    """
    unit = max(1, n // 20)
    idx: list[int] = []
    f, phase = 0, 0
    while f < n:
        drive = 3 * unit
        idx.extend(range(f, min(n, f + drive)))
        f = min(n, f + drive)
        if f >= n:
            break
        if phase % 2 == 0:
            idx.extend([f - 1] * (2 * unit))  # stopped: the same place, again and again
        else:
            f += unit  # skipped: the test jumps ahead
        phase += 1
    return np.asarray(idx, dtype=np.int64)


def variable_speed(n: int) -> np.ndarray:
    """Smoothly varying speed between about 0.5x and 2x (a sine in time)."""
    idx, s, t = [], 0.0, 0
    while s < n - 0.5:
        idx.append(int(round(s)))
        s += 1.25 + 0.75 * np.sin(2 * np.pi * t / max(8, n / 3))
        t += 1
    return np.minimum(np.asarray(idx, dtype=np.int64), n - 1)


def offset(n: int) -> np.ndarray:
    """The test starts a sixth of the way along the route (a constant offset)."""
    return np.arange(n // 6, n)


VARIANTS: dict[str, Callable[[int], np.ndarray]] = {
    "double_speed": double_speed,
    "half_speed": half_speed,
    "stop_and_go": stop_and_go,
    "variable_speed": variable_speed,
    "offset": offset,
}


def retime(n: int, variant: str) -> np.ndarray:
    """Source frame of every test frame for a named variant of an ``n``-frame run."""
    if variant not in VARIANTS:
        raise RetimeError(f"unknown re-timing {variant!r}; choose from {', '.join(VARIANTS)}")
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 10:
        raise RetimeError(f"a run to re-time needs at least 10 frames, got {n!r}")
    idx = VARIANTS[variant](int(n))
    assert idx.min() >= 0 and idx.max() < n
    return idx
