"""The one result type every matcher returns: max-flow, SeqSLAM, ABLE-M, nearest neighbour.

Conventions (shared by the metrics, the environment and the CLI):
- one row per test frame ``j`` (``m`` of them) and one row per reference ``i`` (``N``);
- ``score`` is lower-is-better (a cost or a distance ratio): a query is *accepted* at
  threshold ``t`` when ``score <= t`` (the paper's eq. 8);
- ``-1`` marks "no match" in integer arrays, ``inf`` in float ones.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class Matches:
    """Per-test-frame matches against N references.

    Attributes:
        method: who made them ("maxflow", "seqslam", ...).
        best_ref: ``(m,)`` int, the reference of the global best match.
        best_frame: ``(m,)`` int, its frame index in that reference.
        score: ``(m,)`` float, lower is better; the PR threshold sweeps it.
        local_frame: ``(N, m)`` int, the best local match in every reference.
        local_cost: ``(N, m)`` float, its score.
        ranked_ref, ranked_frame: optional ``(m, K)`` candidates best first (for recall@K);
            every method offers ``K = 10`` (:mod:`aligner.candidates`), the best match first.
        info: parameters and timings (seconds) of the run, JSON-friendly.
    """

    method: str
    best_ref: np.ndarray
    best_frame: np.ndarray
    score: np.ndarray
    local_frame: np.ndarray
    local_cost: np.ndarray
    ranked_ref: np.ndarray | None = None
    ranked_frame: np.ndarray | None = None
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.best_ref = np.asarray(self.best_ref, dtype=np.int64)
        self.best_frame = np.asarray(self.best_frame, dtype=np.int64)
        self.score = np.asarray(self.score, dtype=np.float64)
        self.local_frame = np.atleast_2d(np.asarray(self.local_frame, dtype=np.int64))
        self.local_cost = np.atleast_2d(np.asarray(self.local_cost, dtype=np.float64))
        m = len(self.best_ref)
        for name in ("best_frame", "score"):
            if getattr(self, name).shape != (m,):
                raise ValueError(f"Matches.{name} has shape {getattr(self, name).shape}, expected ({m},)")
        if self.local_frame.shape != self.local_cost.shape or self.local_frame.shape[1] != m:
            raise ValueError(
                f"Matches.local_frame {self.local_frame.shape} and local_cost {self.local_cost.shape} "
                f"must both be (N, {m})"
            )
        if (self.ranked_ref is None) != (self.ranked_frame is None):
            raise ValueError("Matches.ranked_ref and ranked_frame go together")
        if self.ranked_ref is not None:
            self.ranked_ref = np.asarray(self.ranked_ref, dtype=np.int64)
            self.ranked_frame = np.asarray(self.ranked_frame, dtype=np.int64)
            if self.ranked_ref.shape != self.ranked_frame.shape or self.ranked_ref.shape[0] != m:
                raise ValueError("Matches.ranked_ref/ranked_frame must both be (m, K)")

    @property
    def num_queries(self) -> int:
        return len(self.best_ref)

    @property
    def num_references(self) -> int:
        return self.local_frame.shape[0]
