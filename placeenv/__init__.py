"""placeenv: the Gymnasium environment PlaceMatch-v0, its wrappers and agents.

``import placeenv`` registers the environment, so both of these work::

    import gymnasium as gym, placeenv
    env = gym.make("PlaceMatch-v0")            # the small "demo" scenario
    env = gym.make("placeenv:PlaceMatch-v0")   # imports placeenv itself
    env = gym.make("PlaceMatch-v0", config={"obs_type": "descriptor"})  # highway-env style

and two variants with a discrete action space for Stable-Baselines3 (descriptor
observations by default; see :mod:`placeenv.wrappers`)::

    PPO("MlpPolicy", gym.make("PlaceMatchDiscrete-v0"))   # every map frame + abstain
    PPO("MlpPolicy", gym.make("PlaceMatchWindowed-v0"))   # offsets around max-flow's guess + abstain

Importing this package is light on purpose (no renderer, no aligner): the environment
class lives in :mod:`placeenv.env` and is only imported by ``gym.make``.
"""
from __future__ import annotations

from gymnasium.envs.registration import register, registry

ENV_ID = "PlaceMatch-v0"
DISCRETE_ENV_ID = "PlaceMatchDiscrete-v0"
WINDOWED_ENV_ID = "PlaceMatchWindowed-v0"
# placeenv.env.MAX_EPISODE_STEPS, repeated so that importing placeenv stays light
_MAX_EPISODE_STEPS = 100_000

_ENTRY_POINTS = {
    ENV_ID: "placeenv.env:PlaceMatchEnv",
    DISCRETE_ENV_ID: "placeenv.wrappers:make_discrete_env",
    WINDOWED_ENV_ID: "placeenv.wrappers:make_windowed_env",
}

# Re-importing (e.g. in a spawned vector-env worker) must not re-register.
for _id, _entry in _ENTRY_POINTS.items():
    if _id not in registry:
        register(id=_id, entry_point=_entry, max_episode_steps=_MAX_EPISODE_STEPS)

__all__ = ["ENV_ID", "DISCRETE_ENV_ID", "WINDOWED_ENV_ID"]
