"""Playing an agent through an episode and keeping what it did, for comparing two agents."""
from __future__ import annotations

from typing import Any

import gymnasium as gym


def episode_actions(env: gym.Env, agent: Any, seed: int = 0) -> list[tuple[int, int, int, float, str]]:
    """Per step (reference, frame, abstain, confidence, agent.last["mode"]) over one episode."""
    obs, info = env.reset(seed=seed)
    agent.reset(info["map"], info)
    out = []
    while True:
        a = agent.act(obs, info)
        out.append((int(a["reference"]), int(a["frame"]), int(a["abstain"]), float(a["confidence"]), agent.last.get("mode", "")))
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            return out
