"""Undergrowth: hedges and small leafy shrubs near the way (buried by snow, bare when leafless)."""
from __future__ import annotations

import numpy as np

from .base import Collector, place, smooth_noise, templates, Site


def hedges(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Hedges in seeded stretches beside the way."""
    hcfg = world.conf["hedges"]
    s_lo, s_hi = world.route.extent
    for side in (1, -1):
        n = rng.poisson(float(hcfg["density"]) * (s_hi - s_lo))
        if n == 0:
            continue
        s = np.sort(rng.uniform(s_lo, s_hi, n))
        length = rng.uniform(*hcfg["length"], n)
        lat = world.kerb + rng.uniform(0.5, 4.0, n)
        keep = world.free(side, s, lat, 1.0)
        s, length, lat = s[keep], length[keep], lat[keep]
        hh = rng.uniform(*hcfg["height"], len(s))
        pos = world.frame(s, side * lat)
        boxes = place(templates()["box"], np.column_stack([length, rng.uniform(0.8, 1.6, len(s)), hh]), world.route.yaw(s), pos)
        col.add("hedge", s, boxes, np.ones((len(s), 3)), tint=rng.uniform(-1, 1, (len(s), 3)))


def shrubs(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Small leafy shrubs near the way (buried by deep snow, bare when leafless)."""
    sc = world.conf["shrubs"]
    dens = float(sc["density"])
    if dens <= 0:
        return
    s_lo, s_hi = world.route.extent
    for side in (1, -1):
        patch = smooth_noise(rng, scale=40.0)
        n = rng.poisson(dens * (s_hi - s_lo) * 2.0)
        s = rng.uniform(s_lo, s_hi, n)
        s = s[rng.random(n) < patch(s)]  # thickets and gaps
        lo, hi = sc["lateral"]
        lat = world.kerb + lo + rng.exponential((hi - lo) / 3.0, len(s)).clip(0, hi - lo)
        keep = world.free(side, s, lat, 0.5)
        s, lat = s[keep], lat[keep]
        k = len(s)
        if k == 0:
            continue
        r = rng.uniform(*sc["size"], k)
        pos = world.frame(s, side * lat, 0.3 * r)
        blob = place(templates()["blob"], np.column_stack([r, r * rng.uniform(0.7, 1.3, k), r * rng.uniform(0.6, 1.0, k)]),
                      rng.uniform(0, 2 * np.pi, k), pos)
        leaf = rng.uniform(0.6, 1.3, (k, blob.shape[1], 1)) * np.ones((1, 1, 3))
        col.add("shrub", s, blob, leaf, tint=rng.uniform(-1, 1, (k, 3)))
