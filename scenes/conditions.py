"""Conditions of a run: time of day, season, weather and the dynamic objects.

A condition is a flat dict of parameters resolved from three named parts (a time of
day, a season, a weather) plus the dynamic-objects settings, with any parameter
overridable. Named condition presets (:data:`CONDITIONS`) pick the three parts, so a
run can say ``"condition": "winter"`` or ``{"preset": "night", "fog_density": 0.01}``
or ``{"time": "dusk", "season": "autumn", "weather": "fog", "dynamic_seed": 4}``.

Surface and sky colours are sRGB in [0, 1] (``foliage_color``, ``grass_color``, ``sky_*``,
``fog_color``); light colours and the ambient term are linear factors. Angles in degrees,
fog densities per metre.
"""
from __future__ import annotations

import copy
from typing import Any

#: times of day: the sun, the sky and the lights that are switched on
TIMES: dict[str, dict[str, Any]] = {
    "day": {
        "sun_elevation_deg": 50.0, "sun_azimuth_deg": 150.0,  # azimuth: from +x, counter-clockwise
        "sun_color": [1.0, 0.97, 0.92], "sun_intensity": 3.2,
        "ambient": [0.34, 0.36, 0.40],
        "sky_top": [0.35, 0.55, 0.85], "sky_horizon": [0.75, 0.83, 0.93],
        "lamps_on": False, "headlight": False, "window_light": 0.0,
    },
    "morning": {
        "sun_elevation_deg": 14.0, "sun_azimuth_deg": 80.0,
        "sun_color": [1.0, 0.82, 0.62], "sun_intensity": 2.6,
        "ambient": [0.26, 0.26, 0.30],
        "sky_top": [0.45, 0.60, 0.85], "sky_horizon": [0.95, 0.85, 0.72],
        "lamps_on": False, "headlight": False, "window_light": 0.0,
    },
    "noon": {
        "sun_elevation_deg": 72.0, "sun_azimuth_deg": 180.0,
        "sun_color": [1.0, 1.0, 0.97], "sun_intensity": 3.6,
        "ambient": [0.38, 0.40, 0.44],
        "sky_top": [0.30, 0.50, 0.88], "sky_horizon": [0.72, 0.82, 0.95],
        "lamps_on": False, "headlight": False, "window_light": 0.0,
    },
    "afternoon": {
        "sun_elevation_deg": 28.0, "sun_azimuth_deg": 250.0,
        "sun_color": [1.0, 0.92, 0.80], "sun_intensity": 3.0,
        "ambient": [0.30, 0.30, 0.34],
        "sky_top": [0.40, 0.58, 0.85], "sky_horizon": [0.85, 0.85, 0.86],
        "lamps_on": False, "headlight": False, "window_light": 0.0,
    },
    "dusk": {
        "sun_elevation_deg": 3.0, "sun_azimuth_deg": 290.0,
        "sun_color": [1.0, 0.55, 0.30], "sun_intensity": 1.2,
        "ambient": [0.10, 0.09, 0.13],
        "sky_top": [0.25, 0.28, 0.50], "sky_horizon": [0.95, 0.60, 0.42],
        "lamps_on": True, "headlight": True, "window_light": 0.35,
    },
    "night": {
        # a faint bluish moon keeps silhouettes against the sky, as in real night footage
        "sun_elevation_deg": 40.0, "sun_azimuth_deg": 200.0,
        "sun_color": [0.55, 0.65, 1.0], "sun_intensity": 0.06,
        "ambient": [0.012, 0.013, 0.02],
        "sky_top": [0.02, 0.03, 0.07], "sky_horizon": [0.08, 0.08, 0.12],
        "lamps_on": True, "headlight": True, "window_light": 0.6,
    },
}

#: seasons: foliage, ground, snow
SEASONS: dict[str, dict[str, Any]] = {
    "spring": {
        "foliage": 0.75, "foliage_color": [0.45, 0.65, 0.25], "foliage_variation": 0.12,
        "grass_color": [0.45, 0.65, 0.28], "snow": 0.0,
    },
    "summer": {
        "foliage": 1.0, "foliage_color": [0.25, 0.45, 0.15], "foliage_variation": 0.12,
        "grass_color": [0.38, 0.55, 0.22], "snow": 0.0,
    },
    "autumn": {
        "foliage": 0.8, "foliage_color": [0.80, 0.50, 0.15], "foliage_variation": 0.35,
        "grass_color": [0.55, 0.52, 0.28], "snow": 0.0,
    },
    "winter": {
        # deciduous trees bare; conifers keep their needles (foliage_color unused for them)
        "foliage": 0.0, "foliage_color": [0.25, 0.45, 0.15], "foliage_variation": 0.1,
        "grass_color": [0.93, 0.94, 0.96], "snow": 1.0,
    },
}

#: weather: fog blended by depth, sun dimmed by cloud
WEATHER: dict[str, dict[str, Any]] = {
    # a little aerial haze even when clear, so distance reads as distance
    # cloud: fraction of the sun's light blocked, and how far the sky greys to cloud_color
    "clear": {"fog_density": 0.0015, "fog_color": None, "cloud": 0.0, "cloud_color": [0.80, 0.82, 0.85]},
    "overcast": {"fog_density": 0.004, "fog_color": [0.78, 0.80, 0.82], "cloud": 0.7, "cloud_color": [0.80, 0.82, 0.85]},
    "fog": {"fog_density": 0.025, "fog_color": [0.80, 0.82, 0.84], "cloud": 0.8, "cloud_color": [0.80, 0.82, 0.85]},
}

#: parked cars and other things that differ between runs
DYNAMIC_DEFAULTS: dict[str, Any] = {
    "dynamic_seed": 0,  # which slots are taken and where exactly the cars stand
    "parked_cars": 0.6,  # fraction of parking slots occupied
    "car_shift": 1.5,  # metres a car stands away from its slot centre, at most
}

#: named conditions: a time, a season, a weather (and optionally parameter overrides)
CONDITIONS: dict[str, dict[str, Any]] = {
    "day": {"time": "day", "season": "summer", "weather": "clear"},
    "morning": {"time": "morning", "season": "summer", "weather": "clear"},
    "noon": {"time": "noon", "season": "summer", "weather": "clear"},
    "afternoon": {"time": "afternoon", "season": "summer", "weather": "clear"},
    "dusk": {"time": "dusk", "season": "summer", "weather": "clear"},
    "night": {"time": "night", "season": "summer", "weather": "clear"},
    "spring": {"time": "day", "season": "spring", "weather": "clear"},
    "summer": {"time": "day", "season": "summer", "weather": "clear"},
    "autumn": {"time": "day", "season": "autumn", "weather": "overcast"},
    # a northern winter day: low, dim sun behind cloud
    "winter": {"time": "day", "season": "winter", "weather": "overcast", "sun_elevation_deg": 10.0},
    "overcast": {"time": "day", "season": "summer", "weather": "overcast"},
    "fog": {"time": "day", "season": "summer", "weather": "fog"},
    "winter-night": {"time": "night", "season": "winter", "weather": "clear"},
}

PART_KEYS = ("time", "season", "weather")


class ConditionError(ValueError):
    """A condition that cannot be resolved; the message names the bad name or key."""


def _param_keys() -> set[str]:
    keys: set[str] = set(DYNAMIC_DEFAULTS)
    for table in (TIMES, SEASONS, WEATHER):
        for params in table.values():
            keys |= set(params)
    return keys


PARAM_KEYS = frozenset(_param_keys())


def _pick(table: dict[str, dict[str, Any]], kind: str, name: Any) -> dict[str, Any]:
    if name not in table:
        raise ConditionError(f"unknown {kind} {name!r}; known: {', '.join(table)}")
    return copy.deepcopy(table[name])


def resolve_condition(spec: str | dict[str, Any]) -> dict[str, Any]:
    """Resolve a condition name or spec dict into the full flat parameter dict.

    ``spec`` is a name from :data:`CONDITIONS`, or a dict with optional ``"preset"``
    (a name from :data:`CONDITIONS`, default ``"day"``), ``"name"``, the part names
    ``"time"``/``"season"``/``"weather"`` and any parameter (see :data:`PARAM_KEYS`).
    The result names its parts and holds every parameter, so it can be recorded in
    ``run.json`` and compared. Resolving a resolved condition returns it unchanged.

    Raises:
        ConditionError: an unknown condition, part name or parameter key.
    """
    if isinstance(spec, str):
        spec = {"preset": spec}
    if not isinstance(spec, dict):
        raise ConditionError(f"a condition is a name or a dict, got {type(spec).__name__}: {spec!r}")
    spec = dict(spec)
    preset = spec.pop("preset", None)
    if preset is None and not any(k in spec for k in PART_KEYS):
        preset = "day"
    base = _pick(CONDITIONS, "condition", preset) if preset is not None else {}
    name = spec.pop("name", preset if preset is not None else None)
    parts = {k: spec.pop(k, base.get(k, CONDITIONS["day"][k])) for k in PART_KEYS}
    params: dict[str, Any] = {}
    params.update(_pick(TIMES, "time of day", parts["time"]))
    params.update(_pick(SEASONS, "season", parts["season"]))
    params.update(_pick(WEATHER, "weather", parts["weather"]))
    params.update(copy.deepcopy(DYNAMIC_DEFAULTS))
    params.update({k: v for k, v in base.items() if k not in PART_KEYS})
    unknown = sorted(set(spec) - PARAM_KEYS)
    if unknown:
        raise ConditionError(f"unknown condition parameter(s) {unknown}; known: {sorted(PARAM_KEYS)}")
    params.update(copy.deepcopy(spec))
    if name is None:
        name = "-".join(str(parts[k]) for k in PART_KEYS)
    _check(params, name)
    return {"name": name, **parts, **params}


def _check(p: dict[str, Any], name: str) -> None:
    for key in ("sun_intensity", "fog_density", "foliage", "snow", "cloud", "window_light", "parked_cars", "car_shift"):
        if not float(p[key]) >= 0:
            raise ConditionError(f"condition {name!r}: {key} must be >= 0, got {p[key]!r}")
    for key in ("foliage", "snow", "cloud", "parked_cars"):
        if float(p[key]) > 1:
            raise ConditionError(f"condition {name!r}: {key} must be <= 1, got {p[key]!r}")
    for key in ("sun_color", "ambient", "sky_top", "sky_horizon", "foliage_color", "grass_color", "cloud_color"):
        if len(p[key]) != 3:
            raise ConditionError(f"condition {name!r}: {key} must be an RGB triple, got {p[key]!r}")


def fog_color(cond: dict[str, Any]) -> list[float]:
    """The colour distance fades to: the weather's, else the sky at the horizon."""
    c = cond.get("fog_color")
    return list(cond["sky_horizon"]) if c is None else list(c)


def available() -> list[str]:
    """Names of the condition presets."""
    return list(CONDITIONS)
