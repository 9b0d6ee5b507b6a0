"""Road signs: a post and a coloured plate."""
from __future__ import annotations

from typing import Any

import numpy as np

from .base import Collector, place, templates, Site


SIGN_COLORS = np.array([[0.10, 0.30, 0.70], [0.80, 0.10, 0.10], [0.95, 0.80, 0.10], [0.10, 0.50, 0.25], [0.92, 0.92, 0.92]])


def build(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Road signs at seeded places: a post and a plate facing the traffic."""
    spacing = float(world.conf["signs"]["spacing"])
    if spacing <= 0:
        return
    s_lo, s_hi = world.route.extent
    n = rng.poisson((s_hi - s_lo) / spacing)
    s = np.sort(rng.uniform(s_lo, s_hi, n))
    side = np.where(rng.random(n) < 0.5, 1.0, -1.0)
    lat = world.road_half + rng.uniform(0.3, 1.5, n)

    def design(r: np.random.Generator) -> dict[str, Any]:
        return {"w": r.uniform(0.5, 2.2), "h": r.uniform(0.5, 1.4), "post": r.uniform(1.8, 2.8),
                "color": SIGN_COLORS[r.integers(len(SIGN_COLORS))] * r.uniform(0.8, 1.2)}

    ds = [world.design("sign", rng, design) for _ in range(n)]
    if n == 0:
        return
    w = np.array([d["w"] for d in ds])
    h = np.array([d["h"] for d in ds])
    post = np.array([d["post"] for d in ds])
    color = np.array([d["color"] for d in ds])
    base = world.frame(s, side * lat)
    yaw = world.route.yaw(s) + rng.normal(0, 0.15, n)
    tm = templates()
    col.add("pole", s, place(tm["cylinder"], np.column_stack([np.full(n, 0.05), np.full(n, 0.05), post]), yaw, base), [0.6, 0.6, 0.62])
    plate = base + np.column_stack([np.zeros((n, 2)), post])
    # plate faces the traffic: thin along the direction of travel
    col.add("sign", s, place(tm["box"], np.column_stack([np.full(n, 0.06), w, h]), yaw, plate), color)
    # a contrasting inner panel on the side facing the traffic
    inner = plate - 0.035 * np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(n)]) + np.column_stack([np.zeros((n, 2)), 0.25 * h])
    col.add("sign", s, place(tm["box"], np.column_stack([np.full(n, 0.01), w * 0.7, h * 0.5]), yaw, inner), np.clip(1.15 - color, 0.05, 1.0))
