"""Modules imported on first use (the standard library's :class:`importlib.util.LazyLoader`).

A command's start-up is part of what a user waits for: OpenCV's import is ~40 ms, and a
command that reads every descriptor from the cache never decodes or describes a frame.
``cv2 = lazy.module("cv2")`` binds the name now and runs the import at the first
attribute access (``cv2.imdecode``); an import error surfaces there, with its usual message.
"""
from __future__ import annotations

import importlib.util
import sys
from types import ModuleType


def module(name: str) -> ModuleType:
    """``name``, imported at its first attribute access (now, if it already is)."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)
    loader = importlib.util.LazyLoader(spec.loader)
    spec.loader = loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    loader.exec_module(mod)
    return mod
