"""Agents for PlaceMatch-v0, all behind :class:`~placeenv.agents.base.Agent`.

``make_agent("maxflow", {"window": 10})`` builds one by name; :data:`AGENTS` lists them.
"""
from __future__ import annotations

import importlib
from typing import Any

from .base import Agent

#: agent name -> "module:Class" (imported when made, so listing them stays cheap)
AGENTS: dict[str, str] = {
    "maxflow": "placeenv.agents.maxflow:MaxFlowAgent",
    "global": "placeenv.agents.global_align:GlobalAlignAgent",
    "nearest": "placeenv.agents.nearest:NearestNeighbourAgent",
    "seqslam": "placeenv.agents.seqslam:SeqSLAMAgent",
    "oracle": "placeenv.agents.oracle:OracleAgent",
    "random": "placeenv.agents.random:RandomAgent",
    # needs the [rl] extra; made only with a saved model (run-agent --model PATH.zip)
    "ppo": "placeenv.agents.learned:LearnedAgent",
}


def agent_class(name: str) -> type[Agent]:
    """The class registered under ``name``; a clear error for unknown names."""
    if name not in AGENTS:
        raise ValueError(f"unknown agent {name!r}; agents: {', '.join(AGENTS)}")
    module, cls = AGENTS[name].split(":")
    return getattr(importlib.import_module(module), cls)


def make_agent(name: str, config: dict[str, Any] | None = None) -> Agent:
    """An agent by name with its configuration merged over the defaults."""
    return agent_class(name)(config)


def __getattr__(attr: str) -> Any:
    # `from placeenv.agents import MaxFlowAgent` works without importing every agent eagerly
    for path in AGENTS.values():
        module, cls = path.split(":")
        if cls == attr:
            return getattr(importlib.import_module(module), cls)
    raise AttributeError(f"module {__name__!r} has no attribute {attr!r}")


__all__ = ["Agent", "AGENTS", "agent_class", "make_agent"]
