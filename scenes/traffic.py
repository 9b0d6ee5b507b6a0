"""Stop-and-go traffic for the ``stop_and_go`` speed profiles: a 1-D highway-env IDM simulation.

The ego is an ``IDMVehicle`` on one straight ``StraightLane``; traffic lights are
``Obstacle``s that appear and clear at seeded places and times, slow lead vehicles enter
and leave ahead of it (the full description is in :mod:`scenes.speed`, whose
:func:`~scenes.speed.make_profile` calls :func:`simulate`). :func:`validate` checks a
configuration against the IDM's own constants before anything runs.
"""
from __future__ import annotations

import math
import os
from typing import Any, Mapping

import numpy as np

from .speed import SpeedConfigError, _number, _range


# IDM (highway-env's IDMVehicle) constants the validation and simulation rely on.
_IDM_JAM_GAP = 10.0  # IDMVehicle.DISTANCE_WANTED: centre-to-centre gap at standstill, metres
_IDM_COMFORT_DECEL = 5.0  # -IDMVehicle.COMFORT_ACC_MIN, m/s^2
_IDM_MAX_SPEED = 40.0  # Vehicle.MAX_SPEED, m/s


def validate(conf: Mapping[str, Any]) -> None:
    """Check a merged ``stop_and_go`` speed conf against what the IDM can drive (SpeedConfigError names the key)."""
    v0 = _number(conf, "target_speed", low=0.0, strict=True)
    if v0 > _IDM_MAX_SPEED:
        raise SpeedConfigError(
            f"speed conf 'target_speed' must be <= {_IDM_MAX_SPEED} m/s (highway-env's "
            f"Vehicle.MAX_SPEED), got {v0}")
    if conf["initial_speed"] is not None:
        v_init = _number(conf, "initial_speed", low=0.0)
        if v_init > _IDM_MAX_SPEED:
            raise SpeedConfigError(
                f"speed conf 'initial_speed' must be <= {_IDM_MAX_SPEED} m/s, got {v_init}")
    _number(conf, "stops_per_km", low=0.0)
    _number(conf, "min_stop_gap", low=0.0)
    _range(conf, "stop_dwell", low=0.0)
    appear = _number(conf, "appear_distance", low=0.0, strict=True)
    # A light that turns red closer than this cannot be stopped at comfortably: with
    # collisions off (see _stop_and_go) the ego would drive through it.
    need = _IDM_JAM_GAP + v0 ** 2 / (2.0 * _IDM_COMFORT_DECEL)
    if appear < need:
        raise SpeedConfigError(
            f"speed conf 'appear_distance' ({appear} m) is too short to stop from "
            f"target_speed {v0} m/s; it must be >= {need:.1f} m")
    _number(conf, "leads_per_km", low=0.0)
    lo, hi = _range(conf, "lead_speed", strict=True)
    if hi > _IDM_MAX_SPEED:
        raise SpeedConfigError(f"speed conf 'lead_speed' must be <= {_IDM_MAX_SPEED} m/s, got {hi}")
    _range(conf, "lead_follow_distance", strict=True)
    gap = _number(conf, "lead_gap", low=0.0, strict=True)
    if gap <= _IDM_JAM_GAP:
        raise SpeedConfigError(
            f"speed conf 'lead_gap' must be > {_IDM_JAM_GAP} m (IDM's jam gap), got {gap}")
    dt = _number(conf, "dt", low=0.0, strict=True)
    if dt > 0.1:
        raise SpeedConfigError(f"speed conf 'dt' must be <= 0.1 s for a stable IDM, got {dt}")


def _spread(rng: np.random.Generator, n: int, low: float, high: float, min_gap: float
            ) -> np.ndarray:
    """``n`` sorted seeded positions in ``[low, high]``, consecutive ones >= ``min_gap`` apart.

    Fewer than ``n`` when the interval cannot hold them all.
    """
    if high < low:
        return np.zeros(0)
    if min_gap > 0:
        n = min(n, int((high - low) // min_gap) + 1)
    if n <= 0:
        return np.zeros(0)
    # Uniform order statistics in the slack, then the gaps added back: uniform over all
    # placements that respect the minimum gap.
    slack = (high - low) - (n - 1) * min_gap
    return low + np.sort(rng.uniform(0.0, slack, size=n)) + np.arange(n) * min_gap


# Stops and leads keep off the route's ends: the ego needs room to stop after a light
# appears and a lead needs room to be followed.
_STOP_START_MARGIN = 60.0
_STOP_END_MARGIN = 20.0
_LEAD_START_MARGIN = 20.0
_LANE_MARGIN = 1000.0  # lane length beyond the route, so no vehicle nears the lane's end
_STANDSTILL = 1e-3  # m/s: below this the ego counts as standing at a light


def _round(t: float | None) -> float | None:
    return None if t is None else round(float(t), 6)


def simulate(conf: dict[str, Any], route_length: float, fps: float,
             rng: np.random.Generator, max_frames: int | None):
    """A ``stop_and_go`` profile's ``(t, s, v, events)``: the 1-D IDM simulation of :mod:`scenes.speed`'s docstring."""
    # highway-env imports pygame; keep it from opening a display.
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    from highway_env.road.lane import StraightLane
    from highway_env.road.road import Road, RoadNetwork
    from highway_env.vehicle.behavior import IDMVehicle
    from highway_env.vehicle.objects import Obstacle

    km = route_length / 1000.0
    stop_s = _spread(rng, int(round(conf["stops_per_km"] * km)), _STOP_START_MARGIN,
                     route_length - _STOP_END_MARGIN, float(conf["min_stop_gap"]))
    dwell = rng.uniform(*conf["stop_dwell"], size=stop_s.size)
    lead_low, lead_high = conf["lead_follow_distance"]
    lead_spawn = _spread(rng, int(round(conf["leads_per_km"] * km)), _LEAD_START_MARGIN,
                         route_length - lead_low, float(lead_high))
    lead_speed = rng.uniform(*conf["lead_speed"], size=lead_spawn.size)
    lead_dist = rng.uniform(lead_low, lead_high, size=lead_spawn.size)

    network = RoadNetwork()
    network.add_lane("start", "end", StraightLane(
        [0.0, 0.0], [route_length + _LANE_MARGIN, 0.0], speed_limit=None))
    # highway-env draws from road.np_random (e.g. IDMVehicle.randomize_behavior): seed it.
    road = Road(network=network, np_random=np.random.RandomState(int(rng.integers(2**31))))
    v0 = float(conf["target_speed"])
    v_init = v0 if conf["initial_speed"] is None else float(conf["initial_speed"])
    ego = IDMVehicle(road, [0.0, 0.0], heading=0.0, speed=v_init, target_speed=v0,
                     enable_lane_change=False)
    road.vehicles.append(ego)

    def no_collisions(obj: Any) -> Any:
        # The 1-D profile needs no crash physics, and a collision "impact" would shove
        # the ego backwards along s; IDM keeps the gaps.
        obj.collidable = False
        return obj

    no_collisions(ego)
    appear = float(conf["appear_distance"])
    lights: list[Any] = [None] * stop_s.size  # the Obstacle while red
    state = ["pending"] * stop_s.size  # pending -> red -> green
    stood_since = [None] * stop_s.size  # time the ego came to rest at a red light
    green_at = [None] * stop_s.size
    leads: list[tuple[Any, float, int]] = []  # (vehicle, x where it leaves, lead index)
    next_lead = 0
    lead_entered: list[float | None] = [None] * lead_spawn.size

    substeps = max(1, int(math.ceil((1.0 / fps) / float(conf["dt"]))))
    dt = 1.0 / (fps * substeps)
    # A generous bound: crawl behind the slowest lead everywhere and wait at every light.
    horizon = (3.0 * route_length / min(v0, float(conf["lead_speed"][0]))
               + float(dwell.sum()) + 600.0)
    max_steps = int(horizon / dt)
    frames_s = [0.0]
    frames_v = [v_init]
    s_now = 0.0
    step = 0
    ego_clamped = 0  # steps where IDM would have rolled the ego backwards
    while True:
        if frames_s[-1] >= route_length or (max_frames is not None
                                            and len(frames_s) >= max_frames):
            break
        if step >= max_steps:
            raise RuntimeError(
                f"stop-and-go simulation did not reach route_length={route_length} m "
                f"within {horizon:.0f} s (conf {conf})")
        t_now = step * dt
        xs = [v.position[0] for v in road.vehicles]
        for i, x_stop in enumerate(stop_s):
            if state[i] == "pending" and any(0.0 <= x_stop - x <= appear for x in xs):
                lights[i] = no_collisions(Obstacle(road, [float(x_stop), 0.0]))
                road.objects.append(lights[i])
                state[i] = "red"
            if state[i] == "red":
                nearest_red = next(k for k in range(stop_s.size) if state[k] == "red")
                # Held still (IDM braking, not a standing start) before this light.
                if (stood_since[i] is None and nearest_red == i and step > 0
                        and ego.speed <= _STANDSTILL and ego.action["acceleration"] <= 0.0
                        and ego.position[0] < x_stop):
                    stood_since[i] = t_now
                if stood_since[i] is not None and t_now - stood_since[i] >= dwell[i]:
                    road.objects.remove(lights[i])
                    lights[i] = None
                    state[i] = "green"
                    green_at[i] = t_now
        # Enter the next lead when the ego reaches its place, unless a light it could not
        # stop for is just ahead of where it would appear.
        while next_lead < lead_spawn.size and s_now >= lead_spawn[next_lead]:
            x_lead = s_now + float(conf["lead_gap"])
            blocked = leads or any(
                state[i] != "green" and s_now < stop_s[i] <= x_lead + appear / 2
                for i in range(stop_s.size))
            if blocked:
                break  # try again next step; a later place may come first
            lead = no_collisions(IDMVehicle(
                road, [x_lead, 0.0], heading=0.0, speed=float(lead_speed[next_lead]),
                target_speed=float(lead_speed[next_lead]), enable_lane_change=False))
            road.vehicles.append(lead)
            leads.append((lead, x_lead + float(lead_dist[next_lead]), next_lead))
            lead_entered[next_lead] = t_now
            next_lead += 1
        for lead, x_leave, _ in list(leads):
            if lead.position[0] >= x_leave:
                road.vehicles.remove(lead)
                leads.remove((lead, x_leave, _))

        road.act()
        road.step(dt)
        if ego.speed < 0.0:
            ego_clamped += 1
        for v in road.vehicles:
            if v.speed < 0.0:  # IDM's minimum speed is negative: no rolling back
                v.speed = 0.0
        s_now = max(s_now, float(ego.position[0]))
        step += 1
        if step % substeps == 0:
            frames_s.append(s_now)
            frames_v.append(float(ego.speed))

    n = len(frames_s)
    s = np.minimum(np.asarray(frames_s, dtype=np.float64), route_length)
    t = np.arange(n, dtype=np.float64) / fps
    v = np.asarray(frames_v, dtype=np.float64)
    events = {
        "clamped_steps": ego_clamped,
        # Times in seconds, None for a light the run never reached (max_frames).
        "stops": [{"s": float(x), "dwell": float(d), "stood_at": _round(st),
                   "green_at": _round(g)}
                  for x, d, st, g in zip(stop_s, dwell, stood_since, green_at)],
        "leads": [{"enter_s": float(x), "speed": float(sp), "follow_distance": float(fd),
                   "entered_at": _round(e)}
                  for x, sp, fd, e in zip(lead_spawn, lead_speed, lead_dist, lead_entered)],
    }
    return t, s, v, events


