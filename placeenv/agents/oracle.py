"""The oracle: reads the ground truth the environment puts in ``info`` (an upper bound)."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..env import abstain_action, match_action
from .base import Agent


class OracleAgent(Agent):
    """Answers the reference frame nearest to the test frame (from ``info["truth"]``) and
    abstains exactly where no reference frame is within the tolerance: precision and
    recall 1 by construction. Useful to check the scoring, not to localise."""

    name = "oracle"

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        truth = info["truth"]
        if not truth["has_match"]:
            return abstain_action()
        ref = int(np.argmin(truth["error_m"]))
        return match_action(ref, int(truth["frame"][ref]), 1.0)
