"""scenes: the simulator. A world and its conditions -> rendered runs with exact ground truth.

Never imports :mod:`aligner`: what passes between them is a folder of frames plus a table
of ground truth (see :mod:`scenes.dataset`).
"""
from __future__ import annotations

from .dataset import Dataset, DatasetError, Run, load_dataset

__all__ = ["Dataset", "DatasetError", "Run", "load_dataset"]
