"""Random-within-window: a uniform guess among the candidates ``j + k``, ``|k| <= k_max``.

The floor any windowed method must beat: with ``k_max = 5`` and a tolerance of 3 frames on
synchronised sequences it is right 7 times in 11 (~64 %) without looking at a single image.
Every candidate of every reference is equally likely; the score is uniform in [0, 1), so the
PR curve is flat at the guess's accuracy. Seeded: the same seed gives the same guesses.

Candidates for recall@K (``top_k = 10``): further uniform guesses, in the window first and
then outside it (a ``±5`` window holds at most four), each more than two frames from the
earlier ones in its reference.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..matches import Matches
from ..sequences import ImageSequence, list_images
from . import BaselineError, as_reference_list, matches_from_scores, merge_conf

default_conf: dict[str, Any] = {"k_max": 5, "seed": 0, "top_k": 10}


def sequence_length(source: Any, label: str, who: str = "random") -> int:
    """Number of frames of a folder, sequence, array, or an int given directly."""
    if isinstance(source, (int, np.integer)) and not isinstance(source, bool):
        n = int(source)
    elif isinstance(source, (str, Path)):
        n = len(list_images(Path(source)))
    elif isinstance(source, ImageSequence):
        n = len(source)
    else:
        n = len(np.asarray(source))
    if n <= 0:
        raise BaselineError(f"baseline {who!r}: {label} has no frames")
    return n


def sequence_lengths(test: Any, references: Any, who: str) -> tuple[int, list[int]]:
    """Frames of the test and of every reference (an int or a list of them may stand for a sequence)."""
    m = sequence_length(test, "the test sequence", who)
    refs = references if not isinstance(references, (int, np.integer)) else [references]
    refs = as_reference_list(refs, who)
    return m, [sequence_length(r, f"reference {i}", who) for i, r in enumerate(refs)]


def match(test: Any, references: Sequence[Any], conf: dict[str, Any] | None = None) -> Matches:
    """Uniform guesses (seeded); only the lengths of the sequences are used."""
    conf = merge_conf(default_conf, conf, "random")
    m, lengths = sequence_lengths(test, references, "random")
    rng = np.random.default_rng(conf["seed"])
    # argmin of i.i.d. uniforms over the window is a uniform choice among its candidates
    scores = [rng.random((n, m)) for n in lengths]
    info = {"k_max": conf["k_max"], "seed": conf["seed"], "seconds": 0.0}
    return matches_from_scores("random", scores, conf["k_max"], conf["top_k"], info)
