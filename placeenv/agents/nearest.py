"""Single-frame nearest neighbour over every frame of every reference."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..env import match_action
from .base import Agent


class NearestNeighbourAgent(Agent):
    """The reference frame whose descriptor is closest (cosine) to the current frame's.

    No memory of earlier frames: what sequence methods are measured against. The cost is
    the paper's eq. 1, ``1 - cos``; confidence ``1 - cost``; with ``max_cost`` set the
    agent abstains (still naming its guess) when the cost is above it.
    """

    name = "nearest"

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {"max_cost": None}

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        q = self.describe(obs)
        sims = self.map.stacked_descriptors() @ q
        best = int(np.argmax(sims))
        cost = 1.0 - float(sims[best])
        ref, frame = self.map.locate(best)
        max_cost = self.config["max_cost"]
        return match_action(int(ref), int(frame), 1.0 - cost, abstain=max_cost is not None and cost > max_cost)
