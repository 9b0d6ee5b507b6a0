"""Buildings: windowed facades (lit at night), flat or gabled roofs, set back from the footpath."""
from __future__ import annotations

from typing import Any

import numpy as np

from .base import Collector, place, quad_faces, smooth_noise, templates, Site


WALL_PALETTES: dict[str, np.ndarray] = {
    "urban": np.array([
        [0.80, 0.76, 0.68], [0.62, 0.32, 0.24], [0.86, 0.84, 0.80], [0.55, 0.56, 0.58],
        [0.82, 0.66, 0.45], [0.70, 0.74, 0.76], [0.45, 0.38, 0.33], [0.90, 0.88, 0.80],
        [0.66, 0.52, 0.40], [0.40, 0.48, 0.56],
    ]),
    "nordic": np.array([  # falu red, ochre, white and grey-green wooden houses
        [0.60, 0.16, 0.12], [0.80, 0.65, 0.30], [0.92, 0.92, 0.88], [0.78, 0.74, 0.60],
        [0.45, 0.52, 0.46], [0.50, 0.20, 0.16], [0.85, 0.72, 0.45],
    ]),
}


ROOF_COLORS = np.array([[0.40, 0.22, 0.18], [0.30, 0.30, 0.32], [0.52, 0.34, 0.24], [0.20, 0.20, 0.22], [0.55, 0.55, 0.55]])


def _building_design(world: Site, rng: np.random.Generator) -> dict[str, Any]:
    b = world.conf["buildings"]
    pal = WALL_PALETTES[b["palette"]]
    floors = int(rng.integers(int(b["floors"][0]), int(b["floors"][1]) + 1))
    return {
        "length": rng.uniform(*b["length"]), "depth": rng.uniform(*b["depth"]), "floors": floors,
        "wall": pal[rng.integers(len(pal))] * rng.uniform(0.8, 1.15, 3),
        "roof": ROOF_COLORS[rng.integers(len(ROOF_COLORS))] * rng.uniform(0.85, 1.15),
        "gable": bool(rng.random() < float(b["gable_prob"])),
        "bay": rng.uniform(*b["bay"]), "win_w": rng.uniform(0.35, 0.7), "win_h": rng.uniform(0.35, 0.6),
        "glass": np.array([0.16, 0.20, 0.26]) * rng.uniform(0.6, 1.5) + rng.uniform(0, 0.1, 3),
        "shop": bool(floors > 1 and rng.random() < 0.3),
    }


def build(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Buildings along both sides in built-up stretches; records their footprints in ``world._occupied``."""
    b = world.conf["buildings"]
    if float(b["density"]) <= 0:
        return
    s_lo, s_hi = world.route.extent
    for side in (1, -1):
        dens = smooth_noise(rng, scale=250.0)  # built-up and open stretches alternate
        s = s_lo + rng.uniform(0, 10)
        while s < s_hi - 5:
            if rng.random() < float(b["density"]) * (0.4 + 1.2 * dens(s)):
                d = world.design("building", rng, lambda r: _building_design(world, r))
                _building(world, col, side, s, d, rng.uniform(*b["setback"]), rng)
                s += d["length"] + rng.uniform(*b["gap"])
            else:
                s += rng.uniform(*b["open"])


def _building(world: Site, col: Collector, side: int, s0: float, d: dict[str, Any], setback: float,
              rng: np.random.Generator) -> None:
    fh = float(world.conf["buildings"]["floor_height"])
    length, depth = d["length"], d["depth"]
    sc = s0 + 0.5 * length
    lat_in = world.kerb + setback
    height = d["floors"] * fh
    centre = world.frame(np.array([sc]), np.array([side * (lat_in + 0.5 * depth)]))[0]
    yaw = float(world.route.yaw(sc))
    world._occupied[side].append((s0, s0 + length, lat_in, lat_in + depth))
    sarr, yw = np.array([sc]), np.array([yaw])
    tm = templates()
    col.add("wall", sarr, place(tm["box_sides"], np.array([[length, depth, height]]), yw, centre[None]), d["wall"][None])
    top = (centre + [0, 0, height])[None]
    if d["gable"]:
        roof = place(_gable(world, length + 0.4, depth + 0.4, 0.35 * depth + 0.5), np.ones((1, 3)), yw, top)
        col.add("roof", sarr, roof, d["roof"][None])
    else:  # flat roof behind a low parapet
        col.add("roof", sarr, place(tm["box_top"], np.array([[length, depth, 0.3]]), yw, top), d["roof"][None])
        col.add("wall", sarr, place(tm["box_sides"], np.array([[length, depth, 0.3]]), yw, top), (d["wall"] * 0.8)[None])
    # windowed facades: the one facing the road and both ends (the back is never seen)
    t = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    towards_road = np.array([-np.sin(yaw), np.cos(yaw), 0.0]) * (-side)
    for k, (n_out, width, half) in enumerate([(towards_road, length, 0.5 * depth), (t, depth, 0.5 * length), (-t, depth, 0.5 * length)]):
        _windows(world, col, sc, centre + n_out * (half + 0.04), n_out, width, d, fh, rng, front=k == 0)


def _gable(world: Site, length: float, depth: float, rise: float) -> np.ndarray:
    """A pitched roof (two slopes, two gable ends) with its ridge along x, outward winding."""
    L, D = 0.5 * length, 0.5 * depth
    a, b, c, e = [-L, -D, 0], [L, -D, 0], [L, D, 0], [-L, D, 0]
    r0, r1 = [-L, 0, rise], [L, 0, rise]
    return np.array([
        [a, b, r1], [a, r1, r0], [c, e, r0], [c, r0, r1], [b, c, r1], [e, a, r0],
    ], dtype=np.float64)


def _windows(world: Site, col: Collector, sc: float, mid: np.ndarray, n_out: np.ndarray, width: float,
             d: dict[str, Any], fh: float, rng: np.random.Generator, front: bool) -> None:
    """A grid of window quads on the facade centred at ``mid`` (ground level) facing ``n_out``."""
    nb, nf = int(width // d["bay"]), int(d["floors"])
    if nb < 1 or nf < 1:
        return
    up = np.array([0.0, 0.0, 1.0])
    u = np.cross(up, n_out)  # along the facade, so that u x up = n_out (front face outward)
    p0 = mid - 0.5 * width * u
    bay = width / nb
    ww, wh = d["win_w"] * bay, d["win_h"] * fh
    ii, jj = (a.ravel() for a in np.meshgrid(np.arange(nb), np.arange(nf), indexing="ij"))
    x0 = (ii + 0.5) * bay - 0.5 * ww
    z0 = jj * fh + 0.5 * (fh - wh) + 0.2
    wwv, whv = np.full(len(ii), ww), np.full(len(ii), wh)
    if d["shop"] and front:
        g = jj == 0  # ground-floor shop front: wide low glass
        x0[g], wwv[g], z0[g], whv[g] = ii[g] * bay + 0.15, bay - 0.3, 0.4, fh * 0.7
    keep = rng.random(len(ii)) > 0.06  # the odd blank bay breaks the grid
    x0, z0, wwv, whv = x0[keep], z0[keep], wwv[keep], whv[keep]
    k = len(x0)
    if k == 0:
        return
    corner = p0[None] + x0[:, None] * u[None] + z0[:, None] * up[None]
    quads = quad_faces(corner, wwv[:, None] * u[None], whv[:, None] * up[None])
    glass = d["glass"][None] * rng.uniform(0.7, 1.4, (k, 1))
    lit = rng.random(k) < 0.45  # the windows that are lit at night
    s = np.full(k, sc)
    col.add("window", s[~lit], quads[~lit], glass[~lit])
    col.add("window_lit", s[lit], quads[lit], glass[lit])
