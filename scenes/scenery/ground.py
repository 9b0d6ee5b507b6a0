"""Ground and road: the way (asphalt and markings, rail ballast, or paving), kerbs, verges, snowbanks and the textured ground."""
from __future__ import annotations

import numpy as np

from .base import SNOW_COLOR, Collector, face_normals, smooth_noise, Site


def road(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """The way itself (asphalt and markings, rail ballast or paving), kerbs, footpaths and verges."""
    r = world.conf["road"]
    s0, s1 = world.route.extent
    h = world.road_half
    kind = r["kind"]
    if kind == "rail":
        tri, sm = world.strip(s0, s1, -h, h, 0.06)
        col.add("ballast", sm, tri, [0.45, 0.42, 0.38])
        for lat in (-0.75, 0.75):
            for dl in (-0.04, 0.04):  # two faces of a thin rail: top and inner edge read as a line
                tri, sm = world.strip(s0, s1, lat + dl, lat + dl + 0.08, 0.22)
                col.add("marking", sm, tri, [0.72, 0.72, 0.75])
    else:
        asphalt = [0.30, 0.30, 0.31] if kind == "road" else [0.62, 0.60, 0.56]
        tri, sm = world.strip(s0, s1, -h, h, 0.05)
        # faint per-segment variation: patched asphalt, not a uniform sheet
        shade = 1.0 + 0.12 * rng.uniform(-1, 1, len(sm))[:, None] * np.ones(3)
        col.add("road", sm, tri, np.asarray(asphalt) * shade)
        if r["markings"] and kind == "road":
            dash, gap = 3.0, 6.0
            starts = np.arange(s0, s1 - dash, dash + gap)
            col.add("marking", starts + 0.5 * dash, world.ribbons(starts, starts + dash, -0.06, 0.06, 0.07), [0.92, 0.92, 0.88])
            for lat in (-h + 0.3, h - 0.3):
                tri, sm = world.strip(s0, s1, lat - 0.06, lat + 0.06, 0.07)
                col.add("marking", sm, tri, [0.92, 0.92, 0.88])
    sw = float(r["sidewalk"])
    if sw > 0:
        for side in (1, -1):
            tri, sm = world.strip(s0, s1, side * h, side * (h + sw), 0.14)
            col.add("sidewalk", sm, tri, [0.66, 0.65, 0.62])
    # a mown verge strip beyond the footpath gives the ground an edge near the road
    for side in (1, -1):
        tri, sm = world.strip(s0, s1, side * world.kerb, side * (world.kerb + 2.0), 0.03)
        # patchy grass: per-quad shade (snow hides it)
        shade = rng.uniform(0.75, 1.15, (len(sm), 1, 1)) * np.ones((1, 2, 3))
        col.add("verge", sm, tri, shade, tint=np.repeat(rng.uniform(-1, 1, (1, 3)), len(sm), 0))


def snowbanks(world: Site, col: Collector, rng: np.random.Generator) -> None:
    """Ridges of ploughed snow beside the way: painted only when there is snow."""
    s_lo, s_hi = world.route.extent
    step = 2.0
    ss = np.arange(s_lo, s_hi + step, step)
    for side in (1, -1):
        height = 0.25 + 0.75 * smooth_noise(rng, scale=60.0)(ss)
        inner = world.kerb + 0.2
        width = 1.4 + 0.8 * smooth_noise(rng, scale=80.0)(ss)
        rows = [(inner, 0.02 * height), (inner + 0.5 * width, height), (inner + width, 0.02 * height)]
        pts = [np.column_stack([world.route.offset_position(ss, side * np.broadcast_to(lat, ss.shape)), z]) for lat, z in rows]
        tris = []
        for r in range(2):
            a, b, c, d = pts[r][:-1], pts[r][1:], pts[r + 1][1:], pts[r + 1][:-1]
            tris.append(np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1))
        tri = np.concatenate(tris, 0)  # (K, 2, 3, 3)
        flat = tri.reshape(-1, 3, 3)
        down = face_normals(flat)[:, 2] < 0
        flat[down] = flat[down][:, [0, 2, 1]]  # wind every face upwards
        sm = np.tile(0.5 * (ss[:-1] + ss[1:]), 2)
        col.add("snowbank", sm, flat.reshape(tri.shape), SNOW_COLOR)


def ground(world: Site, rng: np.random.Generator) -> None:
    """The ground quad's texture (fields, brightness noise): ``world.ground_texture``, ``world.ground_bounds``."""
    import cv2

    pts = np.concatenate([world.route.position(np.linspace(*world.route.extent, 200))])
    pad = float(world.conf["far_field"]["hill_distance"][1]) * 1.6 + 300.0
    x0, y0 = pts.min(0) - pad
    x1, y1 = pts.max(0) + pad
    world.ground_bounds = (float(x0), float(y0), float(x1), float(y1))
    size = int(world.conf["ground"]["texture"])
    tex = np.ones((size, size, 3), np.float32)
    fields = float(world.conf["ground"]["fields"])
    if fields > 0:
        from scipy.spatial import cKDTree

        area = (x1 - x0) * (y1 - y0)
        n = max(4, int(area / fields ** 2))
        seeds = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
        shade = rng.uniform(0.78, 1.15, (n, 1)) * (1 + rng.uniform(-0.08, 0.08, (n, 3)))
        gx = np.linspace(x0, x1, size)
        gy = np.linspace(y0, y1, size)
        X, Y = np.meshgrid(gx, gy)
        _, lab = cKDTree(seeds).query(np.column_stack([X.ravel(), Y.ravel()]))
        tex *= shade[lab].reshape(size, size, 3).astype(np.float32)
    for octave, amp in ((8, 0.12), (64, 0.08), (256, 0.06)):
        noise = rng.uniform(-1, 1, (octave, octave)).astype(np.float32)
        tex *= (1 + amp * cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC))[..., None]
    # stored as sRGB-ish bytes: pyrender linearises base-colour textures
    world.ground_texture = np.clip(255 * (np.clip(tex, 0, 1.25) / 1.25) ** (1 / 2.2), 0, 255).astype(np.uint8)
