"""A dataset's whole configuration, resolved once at the entrance: preset + overrides -> one frozen plan.

:func:`resolve` is the one place a configuration is merged over defaults and checked:
the preset and the user's overrides (:func:`scenes.presets.get_preset`), then every part
-- size, fps, frame cap, route (:class:`scenes.route.Route`), world (:func:`scenes.world.merge_config`), render
defaults, the dataset camera, the speed configs, and per run its condition
(:func:`scenes.conditions.resolve_condition`), its camera
(:func:`scenes.camera.resolve_camera`) and its speed config with the seed of its profile.
Bad input fails here, with a message naming the field, before anything is rendered.

The result, a :class:`DatasetPlan`, *is* the checked configuration as a read-only dict
(:class:`scenes.frozen.Frozen`: what ``dataset.json`` records and the caches hash, byte
for byte what it was before plans existed) and carries the resolved runs
(:attr:`DatasetPlan.run_specs`). Everything downstream -- :func:`scenes.generate.plan_runs`,
the world, the renderer, the speed profiles -- reads the plan and merges nothing again;
handing a plan to :func:`resolve` returns it unchanged.
"""
from __future__ import annotations

import math

import zlib
from typing import Any, Mapping, NamedTuple

import numpy as np

from . import camera as camera_mod
from . import speed as speed_mod
from .conditions import resolve_condition
from .frozen import Frozen, freeze, thaw
from .route import Route
from .world import merge_config as merge_world

MIN_SIZE, MAX_SIZE = 16, 4096
REQUIRED = ("seed", "size", "fps", "frames", "synchronised", "route", "world", "camera", "speed", "render", "runs",
            "test")


class GenerateError(ValueError):
    """A configuration or output folder that cannot be generated; the message names it."""


class RunSpec(NamedTuple):
    """One run, resolved: what :func:`scenes.generate.plan_runs` turns into poses."""

    name: str
    condition: Frozen  # the full flat condition (scenes.conditions)
    camera: Frozen  # the dataset camera with the run's overrides, checked
    speed: Frozen  # the profile's speed config, merged over its kind's defaults
    speed_seed: int  # the profile's seed (shared by every run when synchronised)


class DatasetPlan(Frozen):
    """The checked configuration of one dataset (a read-only dict) and its resolved runs."""

    __slots__ = ("run_specs",)

    def __init__(self, config: Mapping[str, Any], run_specs: tuple[RunSpec, ...]) -> None:
        super().__init__(config)
        self.run_specs = run_specs

    def __reduce__(self) -> tuple[Any, ...]:
        return (DatasetPlan, (dict(self), self.run_specs))


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def derive_seed(seed: int, *keys: str | int) -> int:
    """A stable non-negative seed from the dataset seed and names (independent of run order)."""
    words = [int(seed)] + [zlib.crc32(k.encode()) if isinstance(k, str) else int(k) for k in keys]
    return int(np.random.SeedSequence(words).generate_state(1)[0])


#: longest route in metres (10x the longest preset): the whole world is built in memory
MAX_ROUTE_LENGTH = 20_000.0


def check_route_extent(route: Any) -> None:
    """Route length and margin finite and at most :data:`MAX_ROUTE_LENGTH` metres."""
    if not isinstance(route, Mapping):
        raise GenerateError(f"route must be a mapping of route settings, got {route!r}")
    for key in ("length", "margin"):
        if key not in route:
            continue
        v = route[key]
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
            raise GenerateError(f"route {key} must be a finite number of metres, got {v!r}")
        if v > MAX_ROUTE_LENGTH:
            raise GenerateError(f"route {key} {v:g} m is too long: at most {MAX_ROUTE_LENGTH:g} m "
                                "(the world of the whole route is built in memory)")


def check_size(size: Any) -> list[int]:
    """``[W, H]`` as ints, or GenerateError naming the bad size."""
    if not isinstance(size, (list, tuple)) or len(size) != 2 or not all(_is_int(v) for v in size):
        raise GenerateError(f"size must be [width, height] in pixels, got {size!r}")
    w, h = int(size[0]), int(size[1])
    if not (MIN_SIZE <= w <= MAX_SIZE and MIN_SIZE <= h <= MAX_SIZE):
        raise GenerateError(f"size {w}x{h} is out of range: width and height must be in [{MIN_SIZE}, {MAX_SIZE}]")
    return [w, h]


def _check(conf: dict[str, Any]) -> tuple[dict[str, Any], tuple[RunSpec, ...]]:
    """Validate and complete a full configuration (a plain copy); resolve its runs."""
    from .render import RENDER_DEFAULTS, check_config as check_render

    missing = [k for k in REQUIRED if k not in conf]
    if missing:
        raise GenerateError(f"config lacks {missing}; start from scenes.presets.get_preset()")
    if not _is_int(conf["seed"]) or conf["seed"] < 0:
        raise GenerateError(f"seed must be a non-negative integer, got {conf['seed']!r}")
    conf["size"] = check_size(conf["size"])
    if isinstance(conf["fps"], bool) or not isinstance(conf["fps"], (int, float)) or not conf["fps"] > 0:
        raise GenerateError(f"fps must be a number > 0, got {conf['fps']!r}")
    if conf["frames"] is not None and (not _is_int(conf["frames"]) or conf["frames"] < 1):
        raise GenerateError(f"frames (the cap on frames per run) must be a positive integer or None, got {conf['frames']!r}")
    if not isinstance(conf["synchronised"], bool):
        raise GenerateError(f"synchronised must be true or false, got {conf['synchronised']!r}")
    check_route_extent(conf["route"])
    conf["route"] = Route(conf["route"], seed=int(conf["seed"])).conf  # merged; RouteError names a bad field
    conf["world"] = merge_world(conf["world"])
    camera_mod.resolve_camera(conf["camera"])  # the dataset camera on its own: its errors unprefixed
    conf["render"] = {**RENDER_DEFAULTS, **conf["render"]}
    check_render(conf["render"])
    seed, sync = int(conf["seed"]), conf["synchronised"]
    shared_speed = speed_mod.merge_config(conf["speed"])
    runs = conf["runs"]
    if not isinstance(runs, dict) or not runs:
        raise GenerateError("config has no runs")
    specs = []
    for name, run in runs.items():
        if not isinstance(name, str) or not name or name.startswith(".") or "/" in name or name != name.strip():
            raise GenerateError(f"run name {name!r} cannot be a folder name")
        try:
            cond = resolve_condition(run["condition"])
            cam = camera_mod.resolve_camera({**conf["camera"], **run.get("camera", {})})
            if run.get("speed") is not None:
                if sync:
                    raise GenerateError("a synchronised dataset shares one speed profile: "
                                        "set the dataset's 'speed', not the run's")
                speed = speed_mod.merge_config(run["speed"])
            else:
                speed = shared_speed
        except ValueError as e:
            raise GenerateError(f"run {name!r}: {e}") from e
        speed_seed = derive_seed(seed, "speed", "shared") if sync else derive_seed(seed, "speed", name)
        specs.append(RunSpec(name, freeze(cond), freeze(cam), freeze(speed), speed_seed))
    if conf["test"] not in runs:
        raise GenerateError(f"test run {conf['test']!r} is not among the runs {list(runs)}")
    return conf, tuple(specs)


def resolve(conf: Mapping[str, Any] | str, overrides: Mapping[str, Any] | None = None) -> DatasetPlan:
    """The frozen, checked plan of a preset name (+ ``overrides``) or of a full configuration.

    A :class:`DatasetPlan` is returned as it is. Raises :class:`GenerateError` (or the
    ValueError of the part at fault: PresetError, ConditionError, CameraError,
    SpeedConfigError, RouteError, WorldError) naming the bad field.
    """
    if isinstance(conf, DatasetPlan) and not overrides:
        return conf
    if isinstance(conf, str):
        from .presets import get_preset

        conf = get_preset(conf, dict(overrides) if overrides else None)
    elif overrides:
        raise GenerateError("overrides go with a preset name; merge them into a configuration with "
                            "scenes.presets.merge first")
    if not isinstance(conf, Mapping):
        raise GenerateError(f"a configuration is a preset name or a dict, got {type(conf).__name__}")
    checked, specs = _check(thaw(conf))
    return DatasetPlan(freeze(checked), specs)


__all__ = ["DatasetPlan", "RunSpec", "GenerateError", "resolve", "check_size", "check_route_extent", "derive_seed",
           "MIN_SIZE", "MAX_SIZE", "MAX_ROUTE_LENGTH"]
