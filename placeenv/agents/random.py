"""A random agent: the chance level of the task."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..env import ReferenceMap, match_action
from .base import Agent


class RandomAgent(Agent):
    """Answers a reference frame drawn uniformly among all frames of the map, with a
    uniform random confidence; abstains with probability ``abstain_prob``."""

    name = "random"

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {"seed": 0, "abstain_prob": 0.0}

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        super().__init__(config)
        p = self.config["abstain_prob"]
        if not 0.0 <= float(p) <= 1.0:
            raise ValueError(f"agent 'random': abstain_prob {p!r} must be in [0, 1]")
        self.rng = np.random.default_rng(self.config["seed"])

    def reset(self, map_info: ReferenceMap, info: dict[str, Any] | None = None) -> None:
        super().reset(map_info, info)
        self._total = int(sum(map_info.lengths))

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        ref, frame = self.map.locate(int(self.rng.integers(self._total)))
        abstain = bool(self.rng.random() < self.config["abstain_prob"])
        return match_action(int(ref), int(frame), float(self.rng.random()), abstain=abstain)
