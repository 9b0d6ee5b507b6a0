"""scenes: the simulator. A world and its conditions -> rendered runs with exact ground truth.

Never imports :mod:`aligner`: what passes between them is a folder of frames plus a table
of ground truth (see :mod:`scenes.dataset`). Importing this package is light: presets and
the generator load on first use, the renderer (pyrender on EGL) only when frames are drawn.

    from scenes import get_preset, generate_dataset, load_dataset
    ds = load_dataset(generate_dataset(get_preset("demo"), "out/demo"))
"""
from __future__ import annotations

import importlib
from typing import Any

from .dataset import Dataset, DatasetError, Run, load_dataset

# name -> (module, attribute), imported on first access
_LAZY = {
    "PRESETS": ("scenes.presets", "PRESETS"),
    "get_preset": ("scenes.presets", "get_preset"),
    "PresetError": ("scenes.presets", "PresetError"),
    "generate_dataset": ("scenes.generate", "main"),  # not "generate": that is the submodule
    "GenerateError": ("scenes.generate", "GenerateError"),
}

__all__ = ["Dataset", "DatasetError", "Run", "load_dataset", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        module, attr = _LAZY[name]
        value = getattr(importlib.import_module(module), attr)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'scenes' has no attribute {name!r}")
