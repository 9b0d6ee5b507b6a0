"""Fences: posts and rails along stretches of the way."""
from __future__ import annotations

import numpy as np

from .base import Collector, place, templates, Site


def build(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Fences along seeded stretches of the way, off the buildings' footprints."""
    f = world.conf["fences"]
    if float(f["prob"]) <= 0:
        return
    s_lo, s_hi = world.route.extent
    box = templates()["box"]
    for side in (1, -1):
        s = s_lo + rng.uniform(0, 30)
        while s < s_hi - 10:
            length = rng.uniform(*f["length"])
            if rng.random() < float(f["prob"]):
                lat = world.kerb + rng.uniform(*f["offset"])
                color = np.array([0.50, 0.36, 0.24]) * rng.uniform(0.75, 1.3) if rng.random() < 0.6 else np.array([0.62, 0.63, 0.65]) * rng.uniform(0.8, 1.2)
                h = float(f["height"]) * rng.uniform(0.7, 1.3)
                spacing = rng.uniform(2.0, 3.2)
                ps = np.arange(s, min(s + length, s_hi), spacing)
                if len(ps) >= 2:
                    pos = world.frame(ps, np.full(len(ps), side * lat))
                    yaw = world.route.yaw(ps)
                    posts = place(box, np.tile([0.12, 0.12, h], (len(ps), 1)), yaw, pos)
                    col.add("fence", ps, posts, color[None].repeat(len(ps), 0))
                    sm = 0.5 * (ps[1:] + ps[:-1])
                    for zr in (0.35 * h, 0.85 * h):
                        rp = world.frame(sm, np.full(len(sm), side * lat), zr)
                        seg = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
                        rails = place(box, np.column_stack([seg, np.full(len(sm), 0.05), np.full(len(sm), 0.09)]),
                                       world.route.yaw(sm), rp)
                        col.add("fence", sm, rails, color[None].repeat(len(sm), 0))
            s += length + rng.uniform(5, 60)
