"""Speed profiles: how a run moves along its route, sampled at a fixed frame rate.

A profile is a function s(t) (arc length along the route, metres) sampled at
``t_j = j / fps`` from ``s = 0`` until the vehicle reaches the end of the route; the last
frame may be clamped at ``route_length``. A faster run therefore has fewer frames.

Kinds (each has its defaults in :func:`default_config`; a user's conf is merged over them):

- ``"constant"``: ``v = speed``.
- ``"smooth"``: speed varying smoothly between ``min_speed`` and ``max_speed`` as a seeded
  sum of a few sinusoids with periods drawn from ``period_range``.
- ``"stop_and_go"``: a 1-D traffic simulation with highway-env. The ego is an
  ``IDMVehicle`` on one straight ``StraightLane`` as long as the route plus a margin (the
  renderer maps s onto the curved route, so a straight 1-D road is all that is needed;
  the margin keeps every vehicle short of the lane's end, past which IDM stops seeing
  the vehicle in front). Stops are traffic lights: an ``Obstacle`` appears on the lane
  when a vehicle comes within ``appear_distance`` of a seeded stop position and is
  removed a seeded dwell time after the ego has come to rest. Slow lead vehicles
  (``IDMVehicle`` with a lower target speed) enter ahead of the ego at seeded places and
  leave after a seeded distance, so the ego follows them for a while. Speeds are clamped
  at zero (IDM alone would roll backwards) and s never decreases.

The stop-and-go simulation itself is :mod:`scenes.traffic`. (At ~425 lines this module is
a little over the project's ~400: the kinds' defaults, their validation and the profile
they build are one reading, and splitting them would scatter each kind over two files.)

Runs that share one profile are *synchronised* (frame j is the same place in each);
runs with their own profiles (another seed or another kind) are *desynchronised*.

Example::

    profile = make_profile(SPEED_PRESETS["car-varying"], route_length=800.0, fps=10.0, seed=3)
    profile.s  # (n,) metres, non-decreasing, in [0, 800]
"""
from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

import placematch_io

from .frozen import Frozen

KINDS = ("constant", "smooth", "stop_and_go")

# Finest integration step in seconds: frames are taken on this grid exactly (``dt`` divides
# the frame period), so no interpolation is needed and a standing vehicle keeps s exactly.
_MAX_DT = 1.0 / 30.0

_DEFAULTS: dict[str, dict[str, Any]] = {
    "constant": {
        "kind": "constant",
        "speed": 10.0,  # m/s
    },
    "smooth": {
        "kind": "smooth",
        "min_speed": 7.0,  # m/s, the profile stays within [min_speed, max_speed]
        "max_speed": 13.0,
        "n_components": 3,  # sinusoids summed
        "period_range": [20.0, 90.0],  # seconds, each component's period drawn uniformly
    },
    "stop_and_go": {
        "kind": "stop_and_go",
        "target_speed": 12.0,  # m/s, the ego's free-flow (IDM desired) speed
        "initial_speed": None,  # m/s at s = 0; None = target_speed
        "stops_per_km": 3.0,  # traffic lights; count = round(stops_per_km * route km)
        "min_stop_gap": 80.0,  # metres between consecutive stop positions
        "stop_dwell": [5.0, 15.0],  # seconds standing still at each stop, drawn uniformly
        "appear_distance": 80.0,  # metres: a light turns red when a vehicle is this close
        "leads_per_km": 2.0,  # slow vehicles that enter ahead of the ego
        "lead_speed": [3.0, 7.0],  # m/s, each lead's target speed, drawn uniformly
        "lead_follow_distance": [100.0, 250.0],  # metres a lead drives before leaving
        "lead_gap": 40.0,  # metres ahead of the ego where a lead enters
        "dt": 1.0 / 20.0,  # seconds, the longest simulation step (divides the frame period)
    },
}

SPEED_PRESETS: dict[str, dict[str, Any]] = {
    # A car at a steady 10 m/s (36 km/h): every run with this preset is synchronised.
    "car-constant": {"kind": "constant", "speed": 10.0},
    # A car whose speed drifts smoothly between 6 and 14 m/s over tens of seconds,
    # like a suburban drive without stops.
    "car-varying": {
        "kind": "smooth",
        "min_speed": 6.0,
        "max_speed": 14.0,
        "n_components": 3,
        "period_range": [20.0, 90.0],
    },
    # Urban driving: 12 m/s free flow, ~3 traffic lights per km with 5-15 s stops at
    # seeded places, ~2 slow lead vehicles per km (3-7 m/s) followed for 100-250 m.
    "car-stop-and-go": {
        "kind": "stop_and_go",
        "target_speed": 12.0,
        "stops_per_km": 3.0,
        "stop_dwell": [5.0, 15.0],
        "leads_per_km": 2.0,
        "lead_speed": [3.0, 7.0],
        "lead_follow_distance": [100.0, 250.0],
    },
    # A pedestrian, 1.2-1.6 m/s (mean 1.4) with gentle variation over 10-60 s, as in
    # Gardens Point Walking.
    "walking": {
        "kind": "smooth",
        "min_speed": 1.2,
        "max_speed": 1.6,
        "n_components": 3,
        "period_range": [10.0, 60.0],
    },
}


class SpeedConfigError(ValueError):
    """A speed-profile configuration or argument that is invalid; the message names it."""


def default_config(kind: str) -> dict[str, Any]:
    """The default configuration of profile ``kind`` (a fresh copy the caller may edit)."""
    if kind not in _DEFAULTS:
        raise SpeedConfigError(
            f"speed profile kind {kind!r} is unknown; expected one of {sorted(_DEFAULTS)}"
        )
    return copy.deepcopy(_DEFAULTS[kind])


@dataclass(frozen=True, eq=False)
class SpeedProfile:
    """One run's motion along its route, sampled at a fixed frame rate.

    Attributes:
        t: (n,) frame times in seconds, ``j / fps``.
        s: (n,) arc length in metres, non-decreasing, within ``[0, route_length]``.
        v: (n,) speed in m/s, never negative.
        conf: the merged configuration that produced it.
        seed: the seed that produced it.
        fps: frame rate in frames per second.
        route_length: length of the route in metres.
        events: what the profile planned (e.g. stop positions), JSON-friendly.
    """

    t: np.ndarray
    s: np.ndarray
    v: np.ndarray
    conf: dict[str, Any]
    seed: int
    fps: float
    route_length: float
    events: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def reaches_end(self) -> bool:
        """Whether the last frame is at the end of the route (False when ``max_frames`` cut it)."""
        return bool(self.s[-1] >= self.route_length)

    def stops(self) -> list[tuple[int, int]]:
        """Runs of frames where the vehicle stands still, as ``(first_frame, last_frame)``.

        A stop is a maximal run of two or more consecutive frames with the same s.
        """
        same = self.s[1:] == self.s[:-1]  # same[j]: frames j and j+1 share s
        if not same.any():
            return []
        edges = np.diff(np.concatenate(([0], same.astype(np.int8), [0])))
        starts = np.flatnonzero(edges == 1)
        ends = np.flatnonzero(edges == -1)  # exclusive in `same`, i.e. last frame index
        return [(int(a), int(b)) for a, b in zip(starts, ends)]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly record: configuration, seed and a summary, not the arrays."""
        return {
            "conf": copy.deepcopy(self.conf),
            "seed": int(self.seed),
            "fps": float(self.fps),
            "route_length": float(self.route_length),
            "n_frames": len(self),
            "duration": float(self.t[-1]),
            "reaches_end": self.reaches_end,
            "stops": [list(st) for st in self.stops()],
            "events": copy.deepcopy(self.events),
        }


# --------------------------------------------------------------------------- validation


def _number(conf: Mapping[str, Any], key: str, *, low: float | None = None,
            strict: bool = False, integer: bool = False) -> float:
    value = conf[key]
    ok_type = isinstance(value, (int, np.integer)) if integer else isinstance(
        value, (int, float, np.integer, np.floating))
    if isinstance(value, bool) or not ok_type or not math.isfinite(float(value)):
        kind = "an integer" if integer else "a finite number"
        raise SpeedConfigError(f"speed conf {key!r} must be {kind}, got {value!r}")
    if low is not None and (value <= low if strict else value < low):
        rel = ">" if strict else ">="
        raise SpeedConfigError(f"speed conf {key!r} must be {rel} {low}, got {value!r}")
    return float(value)


def _range(conf: Mapping[str, Any], key: str, *, low: float = 0.0, strict: bool = False
           ) -> tuple[float, float]:
    value = conf[key]
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise SpeedConfigError(f"speed conf {key!r} must be a pair [low, high], got {value!r}")
    pair = {f"{key}[0]": value[0], f"{key}[1]": value[1]}
    a = _number(pair, f"{key}[0]", low=low, strict=strict)
    b = _number(pair, f"{key}[1]", low=low, strict=strict)
    if a > b:
        raise SpeedConfigError(f"speed conf {key!r} must have low <= high, got {value!r}")
    return a, b


def _validate_constant(conf: Mapping[str, Any]) -> None:
    # Zero speed would never reach the route's end.
    _number(conf, "speed", low=0.0, strict=True)


def _validate_smooth(conf: Mapping[str, Any]) -> None:
    lo = _number(conf, "min_speed", low=0.0)
    hi = _number(conf, "max_speed", low=0.0, strict=True)
    if lo > hi:
        raise SpeedConfigError(
            f"speed conf 'min_speed' ({lo}) must be <= 'max_speed' ({hi})")
    _number(conf, "n_components", low=1, integer=True)
    _range(conf, "period_range", strict=True)


def _validate_stop_and_go(conf: Mapping[str, Any]) -> None:
    from .traffic import validate  # the IDM's limits live with the simulation

    validate(conf)


_VALIDATORS: dict[str, Callable[[Mapping[str, Any]], None]] = {
    "constant": _validate_constant,
    "smooth": _validate_smooth,
    "stop_and_go": _validate_stop_and_go,
}


def merge_config(conf: Mapping[str, Any] | str) -> dict[str, Any]:
    """Merge ``conf`` (a dict or a name in :data:`SPEED_PRESETS`) over its kind's defaults.

    Raises:
        SpeedConfigError: unknown preset, kind or key, or a bad value (named in the message).
    """
    if isinstance(conf, str):
        if conf not in SPEED_PRESETS:
            raise SpeedConfigError(
                f"speed preset {conf!r} is unknown; expected one of {sorted(SPEED_PRESETS)}")
        conf = SPEED_PRESETS[conf]
    if not isinstance(conf, Mapping):
        raise SpeedConfigError(f"speed conf must be a dict or a preset name, got {conf!r}")
    if "kind" not in conf:
        raise SpeedConfigError(f"speed conf needs a 'kind' (one of {list(KINDS)}), got {dict(conf)!r}")
    merged = default_config(conf["kind"])
    unknown = sorted(set(conf) - set(merged))
    if unknown:
        raise SpeedConfigError(
            f"speed conf key {unknown[0]!r} is unknown for kind {conf['kind']!r}; "
            f"known keys: {sorted(merged)}")
    merged.update(copy.deepcopy(dict(conf)))
    _VALIDATORS[merged["kind"]](merged)
    return merged


# --------------------------------------------------------------------------- profiles


def _frames_until_end(s_fine: np.ndarray, v_fine: np.ndarray, step: int, fps: float,
                      route_length: float, max_frames: int | None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Take every ``step``-th sample of a fine s(t) as frames, up to the first at the end."""
    s = s_fine[::step]
    v = v_fine[::step]
    reached = np.flatnonzero(s >= route_length)
    n = int(reached[0]) + 1 if reached.size else s.shape[0]
    if max_frames is not None:
        n = min(n, max_frames)
    s = np.minimum(s[:n], route_length)
    t = np.arange(n, dtype=np.float64) / fps
    return t, s, v[:n].astype(np.float64)


def _constant(conf: dict[str, Any], route_length: float, fps: float,
              rng: np.random.Generator, max_frames: int | None):
    speed = float(conf["speed"])
    # Index of the first frame at the end, computed rather than searched so that s = v t
    # exactly before it; that frame is set to route_length, since v * t can land a rounding
    # error short of it.
    n_end = int(math.ceil(route_length * fps / speed - 1e-9)) + 1
    n = n_end if max_frames is None else min(n_end, max_frames)
    t = np.arange(n, dtype=np.float64) / fps
    s = np.minimum(speed * t, route_length)
    if n == n_end:
        s[-1] = route_length
    v = np.full(n, speed)
    return t, s, v, {}


def _smooth(conf: dict[str, Any], route_length: float, fps: float,
            rng: np.random.Generator, max_frames: int | None):
    k = int(conf["n_components"])
    periods = rng.uniform(*conf["period_range"], size=k)
    phases = rng.uniform(0.0, 2.0 * np.pi, size=k)
    weights = rng.uniform(0.5, 1.0, size=k)
    lo, hi = float(conf["min_speed"]), float(conf["max_speed"])

    def speed_at(t: np.ndarray) -> np.ndarray:
        # Weighted mean of sinusoids lies in [-1, 1], so v stays in [lo, hi] with no clipping
        # (clipping would put kinks in a profile meant to be smooth).
        u = (weights * np.sin(2.0 * np.pi * t[:, None] / periods + phases)).sum(1) / weights.sum()
        return lo + (hi - lo) * 0.5 * (1.0 + u)

    substeps = max(1, int(math.ceil((1.0 / fps) / _MAX_DT)))
    dt = 1.0 / (fps * substeps)
    # v >= (lo+hi)/2 on average; when lo is 0 the mean still moves us forward.
    mean = 0.5 * (lo + hi)
    horizon = route_length / mean * 1.5 + 10.0 * float(conf["period_range"][1])
    n_fine = int(math.ceil(horizon / dt)) + 2
    if max_frames is not None:
        n_fine = min(n_fine, (max_frames - 1) * substeps + 1)
    t_fine = np.arange(n_fine, dtype=np.float64) * dt
    v_fine = speed_at(t_fine)
    s_fine = np.concatenate(([0.0], np.cumsum(0.5 * (v_fine[1:] + v_fine[:-1]) * dt)))
    if max_frames is None and s_fine[-1] < route_length:
        raise SpeedConfigError(
            f"smooth speed profile does not reach route_length={route_length} within "
            f"{horizon:.0f} s; raise 'min_speed'")
    t, s, v = _frames_until_end(s_fine, v_fine, substeps, fps, route_length, max_frames)
    events = {"periods": periods.tolist(), "phases": phases.tolist(), "weights": weights.tolist()}
    return t, s, v, events


def _stop_and_go(conf: dict[str, Any], route_length: float, fps: float,
                 rng: np.random.Generator, max_frames: int | None):
    from .traffic import simulate  # highway-env loads only when a stop-and-go profile is made

    return simulate(conf, route_length, fps, rng, max_frames)


_BUILDERS = {
    "constant": _constant,
    "smooth": _smooth,
    "stop_and_go": _stop_and_go,
}


def make_profile(conf: Mapping[str, Any] | str, route_length: float, fps: float, seed: int,
                 max_frames: int | None = None) -> SpeedProfile:
    """Build the speed profile of one run.

    Args:
        conf: ``{"kind": "constant" | "smooth" | "stop_and_go", ...}`` merged over
            :func:`default_config` of that kind, or a name in :data:`SPEED_PRESETS`.
        route_length: arc length of the route in metres (> 0).
        fps: frame rate in frames per second (> 0).
        seed: seeds every random choice; the same conf and seed give identical arrays.
        max_frames: cap on the number of frames (>= 1), or None for the whole route.

    Raises:
        SpeedConfigError: a bad argument or configuration, before any work.
    """
    # a plan's speed config is merged and checked already (scenes.plan): not again
    merged = dict(conf) if isinstance(conf, Frozen) else merge_config(conf)
    args = {"route_length": route_length, "fps": fps}
    for name, value in args.items():
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not math.isfinite(float(value)) or value <= 0:
            raise SpeedConfigError(f"{name} must be a finite number > 0, got {value!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise SpeedConfigError(f"seed must be a non-negative integer, got {seed!r}")
    if max_frames is not None and (isinstance(max_frames, bool)
                                   or not isinstance(max_frames, (int, np.integer))
                                   or max_frames < 1):
        raise SpeedConfigError(f"max_frames must be an integer >= 1 or None, got {max_frames!r}")
    route_length, fps, seed = float(route_length), float(fps), int(seed)
    rng = np.random.default_rng(seed)
    t, s, v, events = _BUILDERS[merged["kind"]](merged, route_length, fps, rng, max_frames)
    for a in (t, s, v):
        a.setflags(write=False)
    return SpeedProfile(t=t, s=s, v=v, conf=merged, seed=seed, fps=fps,
                        route_length=route_length, events=events)


def plot_profiles(profiles: Mapping[str, SpeedProfile], path: Path | str) -> Path:
    """Draw speed v(t) and position s(t) of named profiles into one PNG, written atomically.

    Stops are shaded on the s(t) panel. Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    if not profiles:
        raise SpeedConfigError("plot_profiles needs at least one profile, got none")
    fig, (ax_v, ax_s) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for name, p in profiles.items():
        (line,) = ax_v.plot(p.t, p.v, lw=1, label=f"{name} ({len(p)} frames)")
        ax_s.plot(p.t, p.s, lw=1, color=line.get_color())
        for first, last in p.stops():
            ax_s.axvspan(p.t[first], p.t[last], color=line.get_color(), alpha=0.15, lw=0)
    ax_v.set_ylabel("speed v [m/s]")
    ax_s.set_ylabel("arc length s [m]")
    ax_s.set_xlabel("time t [s]")
    ax_v.legend(fontsize=8, loc="best")
    ax_v.set_title("speed profiles (shaded: stops)")
    fig.tight_layout()
    return placematch_io.save_figure(fig, path, dpi=100)
