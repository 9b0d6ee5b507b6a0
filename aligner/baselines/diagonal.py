"""The trivial diagonal: test frame ``j`` is frame ``j`` of every reference, no image looked at.

On frame-synchronised ground truth (Gardens Point, Nordland, the synchronised presets) this
guess is right by construction, so it scores 1.000 there: every table on such data shows it
as the floor that "matching ability" must be read against (a large eta flattens the
max-flow surface to exactly this, ``k = 0``). On desynchronised data it is as wrong as the
drift between the runs.

The diagonal has no confidence of its own: the score of each query is a seeded uniform
number (as in :mod:`.random_window`), so its PR curve is flat at its accuracy. (A constant
score would collapse the curve to one point that the anchor ``(R=0, P=1)`` interpolation
rewards with an area of ``R (1 + P) / 2``.) Across references the guess picks, per query, the
reference with the lowest of those numbers; frames beyond a reference's end are no
candidate there. ``k_max`` is accepted and has no effect: ``k = 0`` is in every window.

Candidates for recall@K (:mod:`aligner.candidates`): the guess first, then frame ``j`` of
the other references, then the frames nearest the diagonal (``j -+ 3``, ``j -+ 6``, ... with
the usual suppression), still without looking at an image: the floor of R@K on
synchronised data.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from ..matches import Matches
from . import matches_from_scores, merge_conf
from .random_window import sequence_lengths

default_conf: dict[str, Any] = {"k_max": None, "seed": 0, "top_k": 10}


def match(test: Any, references: Sequence[Any], conf: dict[str, Any] | None = None) -> Matches:
    """Frame ``j`` of every reference, seeded uniform scores; only the lengths are used."""
    conf = merge_conf(default_conf, conf, "diagonal")
    m, lengths = sequence_lengths(test, references, "diagonal")
    rng = np.random.default_rng(conf["seed"])
    scores, rank = [], []
    for n in lengths:
        s = np.full((n, m), np.inf)
        j = np.arange(min(n, m))
        s[j, j] = rng.random(len(j))
        scores.append(s)
        # after every diagonal frame (< 1), the frames by their distance from the diagonal
        off = 1.0 + np.abs(np.arange(n)[:, None] - np.arange(m)[None, :]).astype(np.float64)
        rank.append(np.where(np.isfinite(s), s, off))
    info = {"k_max": conf["k_max"], "seed": conf["seed"], "seconds": 0.0}
    # the window is irrelevant (k = 0 only), so none is applied
    return matches_from_scores("diagonal", scores, None, conf["top_k"], info, rank_scores=rank)
