"""Atomic file writes: a reader sees the old file or the whole new one, never half of one.

The writer itself is :mod:`placematch_io`, shared with ``scenes`` (which may not import
``aligner``); this module re-exports it and adds what needs numpy or matplotlib.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from placematch_io import (NoSpaceError, OutputSet, atomic_path, check_output_folder,  # noqa: F401 (re-exported)
                           save_figure, write_bytes_atomic, write_json_atomic, write_text_atomic)


def jsonable(x: Any) -> Any:
    """``x`` as plain JSON values: numpy numbers and arrays, tuples, paths and non-string keys
    converted; NaN and infinities become ``None`` (JSON has neither)."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, Path):
        return str(x)
    return x
