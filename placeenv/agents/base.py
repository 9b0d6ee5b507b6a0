"""The small interface every PlaceMatch agent implements."""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..env import ReferenceMap


class Agent:
    """An agent for PlaceMatch-v0.

    At the start of every episode call :meth:`reset` with the map (``info["map"]`` of
    ``env.reset``), then per step ``action = agent.act(obs, info)``, where ``info`` is the
    one returned with ``obs``. Actions are built with :func:`placeenv.env.match_action`
    (they carry a confidence in [0, 1] when the agent has one, which the PR curve uses).

    Configuration follows highway-env: :meth:`default_config` merged with the user's
    dict; unknown keys are an error naming them.
    """

    #: name in :data:`placeenv.agents.AGENTS` and in score tables
    name: ClassVar[str] = ""
    #: "image" when the agent needs RGB observations, None when either kind works
    requires_obs: ClassVar[str | None] = None

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """The agent's configuration keys and their defaults."""
        return {}

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        defaults = self.default_config()
        config = dict(config or {})
        unknown = set(config) - set(defaults)
        if unknown:
            raise ValueError(f"agent {self.name!r}: unknown option(s) {sorted(unknown)}; known: {sorted(defaults)}")
        self.config = {**defaults, **config}
        self.map: ReferenceMap | None = None

    def reset(self, map_info: ReferenceMap, info: dict[str, Any] | None = None) -> None:
        """Start an episode against ``map_info`` (the env's :class:`ReferenceMap`)."""
        if not isinstance(map_info, ReferenceMap):
            raise TypeError(f"agent {self.name!r}: reset() needs the env's ReferenceMap (info['map']), got {type(map_info).__name__}")
        self.map = map_info

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:  # pragma: no cover - abstract
        """The action for observation ``obs``."""
        raise NotImplementedError

    def describe(self, obs: np.ndarray) -> np.ndarray:
        """The observation's ``(D,)`` unit descriptor (computed from the frame in image mode)."""
        assert self.map is not None, f"agent {self.name!r}: call reset(map) first"
        obs = np.asarray(obs)
        if obs.ndim == 1:
            return obs.astype(np.float32, copy=False)
        return self.map.describe(obs)[0]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config})"


def run_episode(env: Any, agent: Agent, *, seed: int | None = None, options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Play one episode of ``env`` (wrapped in :class:`~placeenv.wrappers.LocalisationScore`)
    with ``agent``; returns the episode's summary (``info["localisation"]``)."""
    obs, info = env.reset(seed=seed, options=options)
    agent.reset(info["map"], info)
    while True:
        obs, _, terminated, truncated, info = env.step(agent.act(obs, info))
        if terminated or truncated:
            if "localisation" not in info:
                raise RuntimeError("run_episode needs the env wrapped in LocalisationScore")
            return info["localisation"]
