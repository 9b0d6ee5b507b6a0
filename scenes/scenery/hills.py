"""The far field: hills and a skyline of towers, coarser chunks drawn from farther away."""
from __future__ import annotations

import numpy as np

from .base import Collector, place, smooth_noise, templates, Site


def build(world: Site, rng: np.random.Generator) -> None:
    """The far field (``world.far_chunks``): hills and/or a skyline of towers beyond the near scenery."""
    fc = world.conf["far_field"]
    s_lo, s_hi = world.route.extent
    far_len = 200.0
    n = int(np.ceil((s_hi - s_lo) / far_len))
    bounds = [(s_lo + i * far_len, s_lo + (i + 1) * far_len) for i in range(n)]
    mids = np.array([0.5 * (a + b) for a, b in bounds])
    origins = np.column_stack([world.route.position(mids), np.zeros(n)])
    world._far_len = far_len

    def chunk_of(s):
        return np.clip(((np.asarray(s) - s_lo) // far_len).astype(int), 0, n - 1)

    col = Collector(chunk_of, n)
    if fc["hills"]:
        step = 25.0
        ss = np.arange(s_lo - 200, s_hi + 200 + step, step)
        d0, d1 = fc["hill_distance"]
        for side in (1, -1):
            ridge = smooth_noise(rng, n_terms=5, scale=500.0)
            ridge2 = smooth_noise(rng, n_terms=5, scale=300.0)
            hmin, hmax = fc["hill_height"]
            rows = [
                (d0 * np.ones_like(ss), np.zeros_like(ss)),
                (d0 + (d1 - d0) * (0.25 + 0.2 * ridge2(ss)), hmin + (hmax - hmin) * 0.6 * ridge2(ss) ** 2),
                (d0 + (d1 - d0) * (0.6 + 0.2 * ridge(ss)), hmin + (hmax - hmin) * ridge(ss) ** 1.5),
                (d1 * 1.3 * np.ones_like(ss), 0.3 * hmin * np.ones_like(ss)),
            ]
            pts = [world.frame(ss, side * d, z) for d, z in rows]
            quads = []
            for r in range(len(pts) - 1):
                a, b = pts[r][:-1], pts[r][1:]
                c, d = pts[r + 1][1:], pts[r + 1][:-1]
                if side < 0:
                    a, b, c, d = b, a, d, c
                quads.append(np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1))
            tri = np.concatenate(quads, 0)  # (K, 2, 3, 3)
            sm = np.tile(0.5 * (ss[:-1] + ss[1:]), len(pts) - 1)
            shade = rng.uniform(0.75, 1.1, (len(sm), 1)) * np.ones((1, 3))
            col.add("hill", sm, tri, shade, tint=rng.uniform(-1, 1, (len(sm), 3)) * 0.5)
    if fc["skyline"]:
        for side in (1, -1):
            n_t = rng.poisson(float(fc["skyline_density"]) * (s_hi - s_lo))
            s = rng.uniform(s_lo, s_hi, n_t)
            lat = rng.uniform(*fc["skyline_distance"], n_t)
            hh = rng.uniform(*fc["skyline_height"], n_t) * rng.uniform(0.5, 1.0, n_t) ** 2
            pos = world.frame(s, side * lat)
            w = rng.uniform(15, 40, (n_t, 2))
            tw = place(templates()["box"], np.column_stack([w, hh]), rng.uniform(0, np.pi, n_t), pos)
            grey = rng.uniform(0.55, 0.85, (n_t, 1)) * np.array([[1.0, 1.0, 1.04]])
            col.add("far_building", s, tw, grey)
    world.far_chunks = col.chunks(bounds, origins)
