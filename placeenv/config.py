"""The configuration values of PlaceMatch-v0: the allowed choices and their checking.

The keys and their defaults are ``PlaceMatchEnv.default_config()`` (with the spec in
:mod:`placeenv.env`); this module says which values are valid, cheaply, before anything
is generated or loaded.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

OBS_TYPES = ("image", "descriptor")
START_MODES = ("random", "first")
#: configuration keys whose change needs the map and test runs loaded again (the others
#: only change how the next episode is played)
DATA_KEYS = frozenset({"dataset", "scenario", "scenario_seed", "size", "obs_type", "descriptor", "descriptor_conf",
                       "test_run", "references", "tolerance_m"})


def check_config(c: Mapping[str, Any]) -> None:
    """Reject bad configuration values, naming the key (cheap: nothing is loaded)."""
    if c["obs_type"] not in OBS_TYPES:
        raise ValueError(f"obs_type {c['obs_type']!r} must be one of {OBS_TYPES}")
    if c["start"] not in START_MODES:
        raise ValueError(f"start {c['start']!r} must be one of {START_MODES}")
    n = c["episode_length"]
    if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
        raise ValueError(f"episode_length {n!r} must be a positive integer or None")
    t = c["tolerance_m"]
    if isinstance(t, bool) or not (isinstance(t, (int, float)) and math.isfinite(t) and t >= 0):
        raise ValueError(f"tolerance_m {t!r} must be a finite number >= 0")
    for name in ("reward_correct", "reward_wrong", "reward_abstain"):
        value = c[name]
        if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"{name} {value!r} must be a finite number")
    seed = c["scenario_seed"]
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"scenario_seed {seed!r} must be an integer")
    if not isinstance(c["progress"], bool):
        raise ValueError(f"progress {c['progress']!r} must be True or False")
    if c["descriptor_conf"] is not None and not isinstance(c["descriptor_conf"], Mapping):
        raise ValueError(f"descriptor_conf {c['descriptor_conf']!r} must be a dict or None")




__all__ = ["OBS_TYPES", "START_MODES", "DATA_KEYS", "check_config"]
