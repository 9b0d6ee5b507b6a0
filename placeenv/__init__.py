"""placeenv: the Gymnasium environment PlaceMatch-v0, its wrappers and agents.

``import placeenv`` registers the environment, so both of these work::

    import gymnasium as gym, placeenv
    env = gym.make("PlaceMatch-v0")            # the small "demo" scenario
    env = gym.make("placeenv:PlaceMatch-v0")   # imports placeenv itself

Importing this package is light on purpose (no renderer, no aligner): the environment
class lives in :mod:`placeenv.env` and is only imported by ``gym.make``.
"""
from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_ID = "PlaceMatch-v0"

# Re-importing (e.g. in a spawned vector-env worker) must not re-register.
if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="placeenv.env:PlaceMatchEnv")

__all__ = ["ENV_ID"]
