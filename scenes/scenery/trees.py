"""Trees: trunk and canopy blobs, or conifers, in groves and clearings."""
from __future__ import annotations

from typing import Any

import numpy as np

from .base import Collector, place, smooth_noise, templates, Site


BARK = np.array([0.35, 0.26, 0.20])


CONIFER = np.array([0.15, 0.30, 0.17])


def _tree_design(world: Site, rng: np.random.Generator) -> dict[str, Any]:
    t = world.conf["trees"]
    h = rng.uniform(*t["height"])
    return {"height": h, "conifer": bool(rng.random() < float(t["conifer_prob"])),
            "crown": rng.uniform(0.25, 0.45) * h, "squash": rng.uniform(0.7, 1.1),
            "trunk": rng.uniform(0.12, 0.3), "bark": BARK * rng.uniform(0.7, 1.25)}


def build(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Trees in groves and clearings beyond the footpath, off the buildings' footprints."""
    t = world.conf["trees"]
    dens = float(t["density"])
    if dens <= 0:
        return
    s_lo, s_hi = world.route.extent
    tm = templates()
    for side in (1, -1):
        grove = smooth_noise(rng, scale=150.0)
        n = rng.poisson(dens * (s_hi - s_lo) * 2.0)
        s = rng.uniform(s_lo, s_hi, n)
        clus = float(t["clustering"])
        p = (1 - clus) + clus * np.clip(2.0 * grove(s) - 0.5, 0, 1)
        s = s[rng.random(n) < 0.5 * p / max(1e-9, (1 - clus) + clus * 0.5)]
        # more trees near the road than far: lateral ~ lo + exponential
        lo, hi = t["lateral"]
        lat = world.kerb + lo + np.minimum(rng.exponential((hi - lo) / 2.5, len(s)), hi - lo)
        keep = world.free(side, s, lat, 1.5)
        s, lat = np.sort(s[keep]), lat[keep]
        designs = [world.design("tree", rng, lambda r: _tree_design(world, r)) for _ in range(len(s))]
        if not len(s):
            continue
        h = np.array([d["height"] for d in designs])
        crown = np.array([d["crown"] for d in designs])
        squash = np.array([d["squash"] for d in designs])
        trunk = np.array([d["trunk"] for d in designs])
        bark = np.array([d["bark"] for d in designs])
        conifer = np.array([d["conifer"] for d in designs])
        base = world.frame(s, side * lat)
        yaw = rng.uniform(0, 2 * np.pi, len(s))
        tint = rng.uniform(-1, 1, (len(s), 3))
        dec, con = ~conifer, conifer
        # deciduous: trunk, a few bare branches (seen in winter), a canopy blob
        if dec.any():
            th = h[dec] - crown[dec]
            col.add("trunk", s[dec], place(tm["cylinder"], np.column_stack([trunk[dec], trunk[dec], th + 0.6 * crown[dec]]), yaw[dec], base[dec]), bark[dec])
            nd = int(dec.sum())
            for k in range(5):  # limbs leaning out from the trunk: hidden in leaf, bare in winter
                ang = yaw[dec] + k * 2.4 + rng.uniform(-0.3, 0.3, nd)
                z0 = th * rng.uniform(0.65, 1.0, nd)
                bpos = base[dec] + np.column_stack([np.zeros((nd, 2)), z0])
                br = place(tm["cone"], np.column_stack([0.45 * trunk[dec], 0.45 * trunk[dec], crown[dec] * rng.uniform(0.9, 1.5, nd)]),
                            ang, bpos, tilt=rng.uniform(0.45, 0.9, nd))
                col.add("branch", s[dec], br, bark[dec])
            cpos = base[dec] + np.column_stack([np.zeros((nd, 2)), th + crown[dec] * squash[dec]])
            can = place(tm["sphere"], np.column_stack([crown[dec], crown[dec] * rng.uniform(0.8, 1.2, nd), crown[dec] * squash[dec]]), yaw[dec], cpos)
            # per-face shading: the fine texture of leaves, gone with them in winter
            leaf = rng.uniform(0.65, 1.3, (nd, can.shape[1], 1)) * np.ones((1, 1, 3))
            col.add("canopy", s[dec], can, leaf, tint=tint[dec])
        if con.any():
            col.add("trunk", s[con], place(tm["cylinder"], np.column_stack([trunk[con], trunk[con], 0.3 * h[con]]), yaw[con], base[con]), bark[con])
            green = CONIFER * (1 + 0.2 * tint[con])
            for k, (z0, r, hh) in enumerate([(0.2, 0.32, 0.55), (0.45, 0.24, 0.4), (0.68, 0.15, 0.32)]):
                pos = base[con] + np.column_stack([np.zeros((con.sum(), 2)), z0 * h[con]])
                cone = place(tm["cone"], np.column_stack([r * h[con], r * h[con], hh * h[con]]), yaw[con], pos)
                col.add("conifer", s[con], cone, green)
