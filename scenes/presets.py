"""Named dataset configurations: what to generate, documented field by field.

A configuration (what :func:`get_preset` returns and :func:`scenes.generate.main` takes)::

    {
      "name", "description": str,
      "seed": int,                  # world, route, jitter, cars, speed profiles all derive from it
      "size": [W, H],               # frame size in pixels
      "fps": float,                 # frames per second of every run
      "frames": int | None,         # cap on frames per run (None: until the route's end)
      "synchronised": bool,         # True: one shared speed profile, frame j = same place in all runs
      "route": {...},               # scenes.route.ROUTE_DEFAULTS (length in metres, curvature)
      "world": {...},               # scenes.world.WORLD_DEFAULTS (road, buildings, trees, ...)
      "camera": {...},              # scenes.camera.CAMERA_DEFAULTS, the default of every run
      "speed": {...},               # scenes.speed conf or preset name: shared profile when
                                    # synchronised, else the default of every run
      "render": {...},              # scenes.render.RENDER_DEFAULTS
      "runs": {name: {              # in order; the test run is one of them
          "condition": str | dict,  # scenes.conditions name or spec
          "camera": {...},          # overrides of the dataset camera for this run
          "speed": None | {...},    # desynchronised only: this run's profile (None: dataset's)
      }},
      "test": str,                  # the run that plays the new experience
    }

Every field is overridable with a nested dict (:func:`get_preset`); a key that does not
exist is an error naming it, except under ``"runs"``, where a new name adds a run (merged
over :data:`RUN_TEMPLATE`) and ``None`` removes one.
"""
from __future__ import annotations

import copy
from typing import Any

from . import camera as camera_mod
from . import route as route_mod
from . import world as world_mod

RUN_TEMPLATE: dict[str, Any] = {"condition": "day", "camera": {}, "speed": None}


def _render_defaults() -> dict[str, Any]:
    from .render import RENDER_DEFAULTS  # light: pyrender is imported only when rendering

    return copy.deepcopy(RENDER_DEFAULTS)


def base_config() -> dict[str, Any]:
    """The configuration every preset starts from."""
    return {
        "name": "base",
        "description": "",
        "seed": 0,
        "size": [320, 240],
        "fps": 5.0,
        "frames": None,
        "synchronised": False,
        "route": route_mod.default_config(),
        "world": world_mod.default_config(),
        "camera": camera_mod.default_config(),
        "speed": {"kind": "constant", "speed": 10.0},
        "render": _render_defaults(),
        "runs": {},
        "test": None,
    }


def _run(condition: Any, camera: dict[str, Any] | None = None, speed: Any = None) -> dict[str, Any]:
    return {"condition": condition, "camera": dict(camera or {}), "speed": speed}


# Each preset is a nested override of base_config(); get_preset merges it.
_PRESET_OVERRIDES: dict[str, dict[str, Any]] = {
    "nordland-like": {
        "description": (
            "Nordland-like: a train's front camera on a rural line through fields, forest and "
            "hills, the same journey in four seasons. Synchronised (one constant 20 m/s profile: "
            "frame j is the same place in every run), 2.5 m between frames, 2 km. Winter (bare "
            "trees, snow) is the test run."
        ),
        "fps": 8.0,
        "synchronised": True,
        "route": {"length": 2000.0, "control_spacing": 90.0, "max_turn_deg": 20.0},
        "world": {
            "road": {"kind": "rail", "width": 3.2, "sidewalk": 0.0, "markings": False},
            "buildings": {"density": 0.12, "floors": [1, 2], "palette": "nordic", "gable_prob": 0.9,
                          "setback": [6.0, 45.0], "length": [7.0, 16.0], "depth": [6.0, 10.0],
                          "open": [30.0, 140.0], "gap": [4.0, 30.0]},
            # birch-dominated woodland over dense undergrowth: in summer leaves hide most trunks,
            # in winter the trees stand bare and the undergrowth is under snow
            "trees": {"density": 0.3, "lateral": [3.0, 60.0], "conifer_prob": 0.15, "clustering": 0.85,
                      "height": [5.0, 16.0]},
            "hedges": {"density": 0.004},
            "shrubs": {"density": 1.0, "lateral": [0.3, 12.0], "size": [0.5, 1.8]},
            "lamps": {"spacing": 0.0, "side": "none"},
            "poles": {"spacing": 55.0, "kind": "catenary", "side": "right", "height": 7.0, "offset": 1.2},
            "fences": {"prob": 0.3, "offset": [1.5, 8.0]},
            "signs": {"spacing": 220.0},
            "parking": {"prob": 0.0},
            "far_field": {"hills": True, "hill_height": [30.0, 160.0], "hill_distance": [200.0, 650.0]},
            "ground": {"fields": 55.0},
        },
        # a camera on a rail vehicle wobbles far less than one on a car or a walker
        "camera": {"height": 3.0, "fov_deg": 70.0, "pitch_deg": -3.0, "lateral_offset": 0.0,
                   "jitter_yaw_deg": 0.3, "jitter_pitch_deg": 0.2, "jitter_roll_deg": 0.1, "jitter_lateral": 0.03},
        "speed": {"kind": "constant", "speed": 20.0},
        "runs": {
            "spring": _run("spring", {"jitter_seed": 1}),
            "summer": _run("summer", {"jitter_seed": 2}),
            "autumn": _run("autumn", {"jitter_seed": 3}),
            "winter": _run("winter", {"jitter_seed": 4}),
        },
        "test": "winter",
    },
    "stlucia-like": {
        "description": (
            "St Lucia-like: a car's forward camera through a suburb (houses, shops, parked cars, "
            "street lamps, trees, a distant skyline) at five times of day from morning to late "
            "afternoon. Desynchronised: every run drives its own smoothly varying 6-14 m/s "
            "profile; cars are parked differently each time. 1.2 km at 5 fps. The late "
            "afternoon run is the test."
        ),
        "fps": 5.0,
        "route": {"length": 1200.0},
        "world": {"far_field": {"skyline": True, "skyline_density": 0.012}},
        "camera": {"height": 1.5, "fov_deg": 75.0, "lateral_offset": 1.6, "pitch_deg": -2.0},
        "speed": "car-varying",
        "runs": {
            "0845": _run({"preset": "morning", "dynamic_seed": 1}, {"jitter_seed": 1}),
            "1000": _run({"preset": "day", "sun_elevation_deg": 38.0, "sun_azimuth_deg": 105.0,
                          "dynamic_seed": 2}, {"jitter_seed": 2}),
            "1210": _run({"preset": "noon", "dynamic_seed": 3}, {"jitter_seed": 3}),
            "1410": _run({"preset": "afternoon", "dynamic_seed": 4}, {"jitter_seed": 4}),
            "1545": _run({"preset": "afternoon", "name": "late-afternoon", "sun_elevation_deg": 10.0,
                          "sun_azimuth_deg": 275.0, "sun_color": [1.0, 0.78, 0.55], "sun_intensity": 2.4,
                          "dynamic_seed": 5}, {"jitter_seed": 5}),
        },
        "test": "1545",
    },
    "gardens-like": {
        "description": (
            "Gardens Point-like: a pedestrian on a campus walkway between buildings and trees, "
            "walked on its left side by day, on its right side by day and on its right side by "
            "night (lamps and lit windows; no headlight). Synchronised walking profile (1.2-1.6 m/s) at 1 fps, "
            "about 1.4 m between frames, 300 m. night_right is the test, as in the paper."
        ),
        "fps": 1.0,
        "synchronised": True,
        "route": {"length": 300.0, "control_spacing": 35.0, "max_turn_deg": 35.0, "margin": 120.0},
        "world": {
            "road": {"kind": "path", "width": 4.0, "sidewalk": 0.0, "markings": False},
            "buildings": {"density": 0.75, "floors": [2, 6], "setback": [2.0, 10.0], "open": [8.0, 25.0]},
            "trees": {"density": 0.12, "lateral": [1.0, 20.0], "conifer_prob": 0.1},
            "hedges": {"density": 0.04},
            "lamps": {"spacing": 22.0, "side": "alternate", "height": 4.5, "offset": 0.5},
            "parking": {"prob": 0.0},
            "signs": {"spacing": 70.0},
            "view_distance": 160.0,
        },
        "camera": {"height": 1.6, "fov_deg": 65.0, "pitch_deg": -1.0},
        "speed": "walking",
        "runs": {
            "day_left": _run("day", {"lateral_offset": 1.2, "jitter_seed": 1}),
            "day_right": _run("day", {"lateral_offset": -1.2, "jitter_seed": 2}),
            # a pedestrian carries no headlight: lamps and lit windows only
            "night_right": _run({"preset": "night", "headlight": False}, {"lateral_offset": -1.2, "jitter_seed": 3}),
        },
        "test": "night_right",
    },
    "iiith-like": {
        "description": (
            "IIIT-H-like: a car in campus traffic, stopping at lights and crawling behind slow "
            "vehicles (highway-env stop-and-go, each run its own seed: desynchronised), under "
            "sunlight changing from morning to dusk. 1 km at 5 fps. The afternoon run is the test."
        ),
        "fps": 5.0,
        "route": {"length": 1000.0},
        "world": {
            "buildings": {"density": 0.45, "floors": [1, 4], "setback": [3.0, 20.0]},
            "trees": {"density": 0.16, "conifer_prob": 0.05},
            "lamps": {"spacing": 35.0},
            "parking": {"prob": 0.3},
        },
        "camera": {"height": 1.4, "fov_deg": 70.0, "lateral_offset": 1.6},
        "speed": {"kind": "stop_and_go", "target_speed": 10.0, "stops_per_km": 3.0, "leads_per_km": 2.0},
        "runs": {
            "morning": _run({"preset": "morning", "dynamic_seed": 1}, {"jitter_seed": 1}),
            "noon": _run({"preset": "noon", "dynamic_seed": 2}, {"jitter_seed": 2}),
            "dusk": _run({"preset": "dusk", "dynamic_seed": 3}, {"jitter_seed": 3}),
            "afternoon": _run({"preset": "afternoon", "dynamic_seed": 4}, {"jitter_seed": 4}),
        },
        "test": "afternoon",
    },
    "long-route": {
        "description": (
            "Long route: a car's forward camera through 7.6 km of suburb (houses, shops, parked "
            "cars, street lamps, trees, a distant skyline), driven three times, by day, at dusk and "
            "in winter (snow, overcast), each with its own parked cars. Synchronised (one constant "
            "12.5 m/s profile at 5 fps: 2.5 m between frames, frame j is the same place in every "
            "run), 3,000 frames a run: the held-out suite's long generated source "
            "(placeenv.suite_sources), which re-times it by indexing. Winter is the test."
        ),
        "fps": 5.0,
        "frames": 3000,
        "synchronised": True,
        "route": {"length": 7600.0},
        "world": {"far_field": {"skyline": True, "skyline_density": 0.012}},
        "camera": {"height": 1.5, "fov_deg": 75.0, "lateral_offset": 1.6, "pitch_deg": -2.0},
        "speed": {"kind": "constant", "speed": 12.5},
        "runs": {
            "day": _run({"preset": "day", "dynamic_seed": 1}, {"jitter_seed": 1}),
            "dusk": _run({"preset": "dusk", "dynamic_seed": 2}, {"jitter_seed": 2}),
            "winter": _run({"preset": "winter", "dynamic_seed": 3}, {"jitter_seed": 3}),
        },
        "test": "winter",
    },
    "demo": {
        "description": (
            "A small fast scenario for tests and the demo: a 300 m suburban street at 160x120, "
            "three reference runs (day, dusk, winter) driven at a constant 8 m/s on the left of "
            "the road and a night test run on the right (like Gardens Point's night-right) at a "
            "smoothly varying 5-11 m/s (desynchronised). About 760 frames in all."
        ),
        "size": [160, 120],
        "fps": 5.0,
        "route": {"length": 300.0, "margin": 120.0},
        "camera": {"height": 1.5, "fov_deg": 75.0, "lateral_offset": 1.6},
        "speed": {"kind": "constant", "speed": 8.0},
        "runs": {
            "day": _run({"preset": "day", "dynamic_seed": 1}, {"jitter_seed": 1}),
            "dusk": _run({"preset": "dusk", "dynamic_seed": 2}, {"jitter_seed": 2}),
            "winter": _run({"preset": "winter", "dynamic_seed": 3}, {"jitter_seed": 3}),
            # the other side of the road: viewpoint and lighting change at once
            "night": _run({"preset": "night", "dynamic_seed": 4}, {"jitter_seed": 4, "lateral_offset": -1.6},
                          {"kind": "smooth", "min_speed": 5.0, "max_speed": 11.0, "period_range": [10.0, 40.0]}),
        },
        "test": "night",
    },
}


class PresetError(ValueError):
    """An unknown preset or override key; the message names it (and the known ones)."""


def _merge_speed(base: Any, over: Any) -> Any:
    # a speed conf's keys depend on its kind: another kind (or a preset name) replaces it
    if not isinstance(over, dict) or not isinstance(base, dict) or over.get("kind", base.get("kind")) != base.get("kind"):
        return copy.deepcopy(over)
    return {**copy.deepcopy(base), **copy.deepcopy(over)}


def _merge_condition(base: Any, over: Any) -> Any:
    if not isinstance(over, dict):
        return copy.deepcopy(over)
    if isinstance(base, str):
        parts = ("preset", "time", "season", "weather")
        return copy.deepcopy(over) if any(k in over for k in parts) else {"preset": base, **copy.deepcopy(over)}
    return {**copy.deepcopy(base or {}), **copy.deepcopy(over)}


def _merge_run(base: dict[str, Any], over: dict[str, Any], path: str) -> dict[str, Any]:
    if not isinstance(over, dict):
        raise PresetError(f"override {path} must be a dict (a run spec) or None, got {over!r}")
    out = copy.deepcopy(base)
    for k, v in over.items():
        if k not in RUN_TEMPLATE:
            raise PresetError(f"unknown override key {path}.{k}; a run has {sorted(RUN_TEMPLATE)}")
        if k == "condition":
            out[k] = _merge_condition(out[k], v)
        elif k == "speed":
            out[k] = None if v is None else (_merge_speed(out[k], v) if out[k] is not None else copy.deepcopy(v))
        elif k == "camera":
            if not isinstance(v, dict):
                raise PresetError(f"override {path}.camera must be a dict, got {v!r}")
            bad = sorted(set(v) - set(camera_mod.CAMERA_DEFAULTS))
            if bad:
                raise PresetError(f"unknown override key {path}.camera.{bad[0]}; known: {sorted(camera_mod.CAMERA_DEFAULTS)}")
            out[k] = {**out[k], **copy.deepcopy(v)}
    return out


def merge(base: dict[str, Any], over: dict[str, Any], path: str = "") -> dict[str, Any]:
    """Deep-merge ``over`` into a copy of config ``base`` (the rules in the module docstring)."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        where = f"{path}{k}"
        if k not in out:
            raise PresetError(f"unknown override key {where!r}; known at this level: {sorted(out)}")
        if path == "" and k == "runs":
            if not isinstance(v, dict):
                raise PresetError(f"override 'runs' must be a dict of run name -> spec, got {v!r}")
            runs = out["runs"]
            for name, spec in v.items():
                if spec is None:
                    runs.pop(name, None)
                else:
                    runs[name] = _merge_run(runs.get(name, RUN_TEMPLATE), spec, f"runs.{name}")
        elif path == "" and k == "speed":
            out[k] = _merge_speed(out[k], v)
        elif isinstance(out[k], dict) and isinstance(v, dict):
            out[k] = merge(out[k], v, where + ".")
        else:
            out[k] = copy.deepcopy(v)
    return out


def _build(name: str) -> dict[str, Any]:
    conf = merge(base_config(), _PRESET_OVERRIDES[name])
    conf["name"] = name
    return conf


#: every named preset, fully merged; get_preset returns a fresh deep copy to edit freely
PRESETS: dict[str, dict[str, Any]] = {name: _build(name) for name in _PRESET_OVERRIDES}


def available() -> list[str]:
    """Names of the presets."""
    return list(PRESETS)


def get_preset(name: str, overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """The full configuration of preset ``name`` with ``overrides`` deep-merged in.

    Raises:
        PresetError: unknown preset (the message lists the known ones) or an override
            key that does not exist (named with its dotted path).
    """
    if name not in PRESETS:
        raise PresetError(f"unknown preset {name!r}; known presets: {', '.join(PRESETS)}")
    conf = merge(PRESETS[name], overrides or {})
    if overrides and "name" not in overrides:
        conf["name"] = name
    return conf
