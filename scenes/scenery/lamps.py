"""Poles and street lamps (whose heads light up at night, and whose positions the renderer lights from)."""
from __future__ import annotations

import numpy as np

from .base import Collector, place, templates, Site


def lamps(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Street lamps at a spacing; their light positions go to ``world.lamps`` / ``world.lamp_s``."""
    lc = world.conf["lamps"]
    spacing = float(lc["spacing"])
    world.lamps = np.zeros((0, 3))
    world.lamp_s = np.zeros(0)
    if spacing <= 0 or lc["side"] == "none":
        return
    s_lo, s_hi = world.route.extent
    s = np.arange(s_lo + rng.uniform(0, spacing), s_hi, spacing) + rng.uniform(-0.1, 0.1, 1) * spacing
    n = len(s)
    sides = {"left": np.ones(n), "right": -np.ones(n), "alternate": np.where(np.arange(n) % 2 == 0, 1.0, -1.0)}
    if lc["side"] == "both":
        s = np.concatenate([s, s])
        side = np.concatenate([np.ones(n), -np.ones(n)])
    else:
        side = sides[lc["side"]]
    lat = world.road_half + float(lc["offset"])
    h = float(lc["height"]) * rng.uniform(0.95, 1.05, len(s))
    base = world.frame(s, side * lat)
    yaw = world.route.yaw(s)
    tm = templates()
    col.add("lamp_post", s, place(tm["cylinder"], np.column_stack([np.full(len(s), 0.09), np.full(len(s), 0.09), h]), yaw, base), [0.45, 0.46, 0.47])
    arm_len = 1.6
    inward = -side  # arm reaches over the road
    nrm = np.column_stack([-np.sin(yaw), np.cos(yaw), np.zeros(len(s))])
    arm_pos = base + nrm * (inward * arm_len / 2)[:, None] + np.column_stack([np.zeros((len(s), 2)), h - 0.1])
    col.add("lamp_post", s, place(tm["box"], np.column_stack([np.full(len(s), 0.08), np.full(len(s), arm_len), np.full(len(s), 0.08)]), yaw, arm_pos), [0.45, 0.46, 0.47])
    head_pos = base + nrm * (inward * arm_len)[:, None] + np.column_stack([np.zeros((len(s), 2)), h - 0.3])
    col.add("lamp_head", s, place(tm["box"], np.column_stack([np.full(len(s), 0.6), np.full(len(s), 0.3), np.full(len(s), 0.2)]), yaw, head_pos), [0.95, 0.92, 0.80])
    order = np.argsort(s, kind="stable")
    world.lamps = (head_pos - [0, 0, 0.1])[order]
    world.lamp_s = s[order]


def poles(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Utility poles (or catenary masts) at a spacing on one side or both."""
    pc = world.conf["poles"]
    spacing = float(pc["spacing"])
    if spacing <= 0:
        return
    s_lo, s_hi = world.route.extent
    s = np.arange(s_lo + rng.uniform(0, spacing), s_hi, spacing) + rng.normal(0, 0.08 * spacing, 1)
    s = s + rng.normal(0, 0.05 * spacing, len(s))
    side = {"left": 1.0, "right": -1.0}.get(pc["side"], 1.0)
    lat = world.road_half + float(pc["offset"])
    h = float(pc["height"]) * rng.uniform(0.9, 1.1, len(s))
    base = world.frame(s, np.full(len(s), side * lat))
    yaw = world.route.yaw(s)
    tm = templates()
    n = len(s)
    if pc["kind"] == "catenary":
        col.add("pole", s, place(tm["box"], np.column_stack([np.full(n, 0.3), np.full(n, 0.3), h]), yaw, base), [0.55, 0.56, 0.58])
        nrm = np.column_stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)])
        arm = base + nrm * (-side * lat * 0.5) + np.column_stack([np.zeros((n, 2)), h - 0.6])
        col.add("pole", s, place(tm["box"], np.column_stack([np.full(n, 0.12), np.full(n, lat + 0.4), np.full(n, 0.15)]), yaw, arm), [0.55, 0.56, 0.58])
    else:
        col.add("pole", s, place(tm["cylinder"], np.column_stack([np.full(n, 0.13), np.full(n, 0.13), h]), yaw, base), [0.45, 0.35, 0.25])
        cross = base + np.column_stack([np.zeros((n, 2)), h - 0.7])
        col.add("pole", s, place(tm["box"], np.column_stack([np.full(n, 0.12), np.full(n, 1.8), np.full(n, 0.12)]), yaw, cross), [0.45, 0.35, 0.25])
