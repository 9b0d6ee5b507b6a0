"""Helpers of the execution tests: the small dataset they render, and reading a tree.

The dataset is the demo preset shrunk to 48x36 frames and 80 frames per run (two blocks of
40 per run: eight generation tasks over four runs), so a worker can be killed while it
renders and every test stays within seconds.
"""
from __future__ import annotations

from pathlib import Path

from scenes.presets import get_preset

FRAMES = 80
SIZE = [48, 36]
LENGTH = 140.0  # metres: enough for FRAMES frames of every run


def small_conf() -> dict:
    return get_preset("demo", {"size": SIZE, "frames": FRAMES, "route": {"length": LENGTH}})


def files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by relative path (hidden ones too: none may be left)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
