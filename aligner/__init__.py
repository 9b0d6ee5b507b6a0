"""aligner: image sequences -> matches.

The paper's 3D max-flow alignment of one test sequence to many references, its exact
variant, the SeqSLAM and ABLE-M baselines, and the field's metrics.
"""
from __future__ import annotations

from .matches import Matches
from .sequences import ImageSequence, SequenceError, load_sequence

__all__ = ["Matches", "ImageSequence", "SequenceError", "load_sequence"]
