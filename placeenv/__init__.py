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

Importing this package is light on purpose (no renderer, no aligner, and not even
gymnasium): the environment class lives in :mod:`placeenv.env` and is only imported by
``gym.make``. The ``placematch`` command lives in :mod:`placeenv.cli`, so every command
imports this package; gymnasium takes ~0.1 s to import (more than ``placematch --help``
may take in all) and only the commands that run the environment need it. So the
environments are registered as soon as gymnasium is there: now, if it is already
imported, or else by a one-shot import hook the moment it is (``import placeenv`` then
``import gymnasium`` works as well as the other order; a vector-env worker that imports
either first gets them too).
"""
from __future__ import annotations

import importlib.util
import sys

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


def _register() -> None:
    from gymnasium.envs.registration import register, registry

    # Re-importing (e.g. in a spawned vector-env worker) must not re-register.
    for env_id, entry in _ENTRY_POINTS.items():
        if env_id not in registry:
            register(id=env_id, entry_point=entry, max_episode_steps=_MAX_EPISODE_STEPS)


class _RegisterWhenGymnasiumLoads:  # a meta path finder and loader (importlib.abc costs ~10 ms to import)
    """Finds ``gymnasium`` with the other finders, lets its own loader run it, then registers.

    Consulted only until gymnasium is imported (it then leaves ``sys.meta_path``); the
    module keeps its own loader and spec, so nothing else sees a difference.
    """

    def find_spec(self, fullname, path, target=None):
        if fullname != "gymnasium":
            return None
        sys.meta_path.remove(self)  # one shot: the other finders (all of them) find it
        spec = importlib.util.find_spec(fullname)
        if spec is None or spec.loader is None:
            return spec
        self._loader = spec.loader
        spec.loader = self
        return spec

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module) -> None:
        module.__loader__ = module.__spec__.loader = self._loader
        self._loader.exec_module(module)
        _register()


if "gymnasium" in sys.modules:
    _register()
elif not any(type(f).__qualname__ == _RegisterWhenGymnasiumLoads.__qualname__ for f in sys.meta_path):  # reload: once
    sys.meta_path.insert(0, _RegisterWhenGymnasiumLoads())

__all__ = ["ENV_ID", "DISCRETE_ENV_ID", "WINDOWED_ENV_ID"]
