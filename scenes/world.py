"""The world: scenery placed along the route from a seed.

Ground and road, buildings with windowed facades, trees (trunk + canopy, or conifers),
hedges, poles and street lamps, fences, signs, parking slots for the cars a condition
parks, and a far field of hills and/or a skyline. Shapes are trimesh primitives
(:func:`_templates`), instanced with numpy: every kind of object is placed in one
vectorised transform of its template, never triangle by triangle.

The scenery is cut into chunks of ``chunk_length`` metres of route. A chunk holds, per
*part* (wall, window, canopy, ...), flat-shaded triangles in chunk-local coordinates and
their base colours. A condition paints the parts (:meth:`World.paint`: foliage by
season, snow on upward faces, lit windows and lamp heads at night) and the renderer
turns each painted chunk into one pyrender mesh with one primitive per material, so a
frame costs a handful of draw calls whatever the route length.

Nothing repeats along the route unless asked: every building, tree and sign draws its
own sizes and colours. ``repetitiveness`` is the fraction of objects drawn instead
from a small pool of ``template_pool`` shared designs, the knob for perceptual aliasing.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from .route import Route

WORLD_DEFAULTS: dict[str, Any] = {
    "chunk_length": 80.0,  # metres of route per chunk (the unit of visibility culling; few draw calls)
    "view_distance": 260.0,  # chunks this far ahead are drawn
    "behind": 20.0,  # and this far behind (a wide lens sees beside the camera)
    "far_view": 1000.0,  # far field (hills, skyline) drawn this far ahead
    "repetitiveness": 0.0,  # fraction of objects drawn from the shared template pool
    "template_pool": 3,  # designs in that pool, per kind of object
    "road": {
        "kind": "road",  # "road" (asphalt, markings), "rail" (ballast, two rails), "path" (paving)
        "width": 10.0,  # two lanes and a parking strip each side
        "sidewalk": 2.0,  # width of the raised kerb/footpath on each side (0: none)
        "markings": True,
    },
    "buildings": {
        "density": 0.6,  # chance that a stretch of frontage is built up
        "length": [8.0, 26.0],  # along the road
        "depth": [8.0, 16.0],
        "floors": [1, 5],
        "floor_height": 3.0,
        "setback": [2.0, 12.0],  # from the footpath's outer edge
        "gap": [1.0, 10.0],  # between neighbouring buildings
        "open": [10.0, 45.0],  # length of an unbuilt stretch
        "gable_prob": 0.35,  # pitched roof instead of flat
        "palette": "urban",  # "urban" or "nordic" (wooden houses: red, ochre, white)
        "bay": [2.6, 4.0],  # window spacing along a facade
    },
    "trees": {
        "density": 0.10,  # trees per metre of route per side
        "lateral": [3.0, 40.0],  # metres beyond the footpath
        "height": [5.0, 13.0],
        "conifer_prob": 0.25,
        "clustering": 0.7,  # 0: uniform; 1: groves and clearings
    },
    "hedges": {"density": 0.015, "length": [3.0, 14.0], "height": [0.8, 1.8]},
    # undergrowth: small leafy blobs near the way (buried by snow, bare when leafless)
    "shrubs": {"density": 0.03, "lateral": [0.5, 10.0], "size": [0.4, 1.4]},
    "lamps": {"spacing": 32.0, "side": "alternate", "height": 7.0, "offset": 0.6},
    "poles": {"spacing": 0.0, "side": "right", "height": 9.0, "offset": 2.5, "kind": "utility"},
    "fences": {"prob": 0.35, "length": [15.0, 70.0], "height": 1.3, "offset": [0.5, 3.0]},
    "signs": {"spacing": 55.0},
    "parking": {"prob": 0.5, "slot": 6.5, "stretch": [20.0, 60.0]},
    "far_field": {
        "hills": True,
        "hill_height": [15.0, 80.0],
        "hill_distance": [260.0, 700.0],
        "skyline": False,
        "skyline_distance": [180.0, 420.0],
        "skyline_height": [25.0, 110.0],
        "skyline_density": 0.05,  # towers per metre of route per side
    },
    "ground": {"texture": 1024, "fields": 90.0},  # texture size; mean field size in metres (0: none)
}

#: snow cover of upward faces per part (1: full, as snow settles; road: slush)
SNOW_COVER: dict[str, float] = {
    "roof": 1.0, "hill": 0.9, "hedge": 0.7, "conifer": 0.6, "verge": 1.0, "sidewalk": 0.85,
    "road": 0.35, "marking": 0.3, "ballast": 0.8, "wall": 0.8, "fence": 0.8, "car": 0.9,
    "far_building": 0.6, "sign": 0.5, "pole": 0.5, "lamp_post": 0.5, "trunk": 0.6, "branch": 0.6,
}
# Colours are sRGB in [0, 1], as one would pick them; paint() converts to linear for lighting.
SNOW_COLOR = np.array([0.94, 0.95, 0.97], dtype=np.float32)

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
CAR_COLORS = np.array([
    [0.75, 0.75, 0.77], [0.12, 0.12, 0.13], [0.70, 0.10, 0.10], [0.15, 0.25, 0.55], [0.92, 0.92, 0.92],
    [0.50, 0.52, 0.54], [0.20, 0.40, 0.25], [0.85, 0.70, 0.20],
])
SIGN_COLORS = np.array([[0.10, 0.30, 0.70], [0.80, 0.10, 0.10], [0.95, 0.80, 0.10], [0.10, 0.50, 0.25], [0.92, 0.92, 0.92]])
BARK = np.array([0.35, 0.26, 0.20])
CONIFER = np.array([0.15, 0.30, 0.17])

#: parts drawn with the emissive material when the condition lights them
EMISSIVE_PARTS = ("lamp_head", "window_lit")
#: parts whose colour the season sets: canopy (foliage colour), verge/hedge (grass/foliage)
SEASON_PARTS = ("canopy", "hedge", "verge", "hill")


class WorldError(ValueError):
    """A world config that cannot be built; the message names the field."""


def default_config() -> dict[str, Any]:
    """The world config every preset starts from (a deep copy)."""
    return copy.deepcopy(WORLD_DEFAULTS)


def merge_config(conf: dict[str, Any] | None) -> dict[str, Any]:
    """Deep-merge ``conf`` over :data:`WORLD_DEFAULTS`; unknown keys are an error naming them."""
    out = default_config()

    def merge(dst: dict, src: dict, path: str) -> None:
        for k, v in src.items():
            if k not in dst:
                raise WorldError(f"unknown world config key {path + k!r}; known: {sorted(dst)}")
            if isinstance(dst[k], dict) and isinstance(v, dict):
                merge(dst[k], v, f"{path}{k}.")
            else:
                dst[k] = copy.deepcopy(v)

    merge(out, conf or {}, "")
    if not float(out["chunk_length"]) > 0:
        raise WorldError(f"world chunk_length must be > 0, got {out['chunk_length']!r}")
    if not 0 <= float(out["repetitiveness"]) <= 1:
        raise WorldError(f"world repetitiveness must be in [0, 1], got {out['repetitiveness']!r}")
    if int(out["template_pool"]) < 1:
        raise WorldError(f"world template_pool must be >= 1, got {out['template_pool']!r}")
    if out["road"]["kind"] not in ("road", "rail", "path"):
        raise WorldError(f"world road.kind must be road, rail or path, got {out['road']['kind']!r}")
    if out["buildings"]["palette"] not in WALL_PALETTES:
        raise WorldError(f"world buildings.palette must be one of {sorted(WALL_PALETTES)}, got {out['buildings']['palette']!r}")
    return out


# --------------------------------------------------------------------------- templates

@lru_cache(maxsize=None)
def _templates() -> dict[str, np.ndarray]:
    """Unit shapes as ``(F, 3, 3)`` triangle arrays; bases at z = 0 where it matters."""
    import trimesh

    def tris(m: "trimesh.Trimesh") -> np.ndarray:
        return np.asarray(m.triangles, dtype=np.float64)

    box = trimesh.creation.box((1.0, 1.0, 1.0))
    box.apply_translation((0, 0, 0.5))
    t = tris(box)
    nz = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])[:, 2]
    side_box = t[np.abs(nz) < 1e-9]  # walls only: tops are drawn as roofs, bottoms never seen
    top_box = t[np.abs(nz) >= 1e-9]
    top_box = top_box[top_box[:, :, 2].mean(1) > 0.5]
    cyl = trimesh.creation.cylinder(radius=1.0, height=1.0, sections=6)
    cyl.apply_translation((0, 0, 0.5))
    cone = trimesh.creation.cone(radius=1.0, height=1.0, sections=8)
    ico = trimesh.creation.icosphere(subdivisions=1)
    ico0 = trimesh.creation.icosphere(subdivisions=0)
    # open-bottom box keeps floating objects (sign plates, lamp heads) closed enough
    return {
        "box": t, "box_sides": side_box, "box_top": top_box, "cylinder": tris(cyl),
        "cone": tris(cone), "sphere": tris(ico), "blob": tris(ico0),
    }


def _place(tmpl: np.ndarray, scale: np.ndarray, yaw: np.ndarray, pos: np.ndarray,
           tilt: np.ndarray | None = None) -> np.ndarray:
    """Instance a template: scale, tilt (about y: +z leans to +x), rotate about z, translate;
    ``(K, F, 3, 3)``."""
    t = tmpl[None] * np.asarray(scale, dtype=np.float64)[:, None, None, :]
    if tilt is not None:
        ct = np.cos(tilt)[:, None, None]
        st = np.sin(tilt)[:, None, None]
        t = np.stack([t[..., 0] * ct + t[..., 2] * st, t[..., 1], -t[..., 0] * st + t[..., 2] * ct], axis=-1)
    c = np.cos(yaw)[:, None, None]
    s = np.sin(yaw)[:, None, None]
    x = t[..., 0] * c - t[..., 1] * s
    y = t[..., 0] * s + t[..., 1] * c
    return np.stack([x, y, t[..., 2]], axis=-1) + np.asarray(pos, dtype=np.float64)[:, None, None, :]


def _quads(p0: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Quads with corner ``p0`` and edges ``u``, ``v`` (each ``(K, 3)``) as ``(K, 2, 3, 3)``.

    Front face (counter-clockwise) is the ``u x v`` side.
    """
    a, b, c, d = p0, p0 + u, p0 + u + v, p0 + v
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1)


def face_normals(tris: np.ndarray) -> np.ndarray:
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


def _smooth_noise(rng: np.random.Generator, n_terms: int = 4, scale: float = 200.0):
    """A seeded smooth function of s in [0, 1]: a few sinusoids of random wavelength."""
    lam = rng.uniform(0.3, 1.5, n_terms) * scale
    ph = rng.uniform(0, 2 * np.pi, n_terms)
    w = rng.uniform(0.5, 1.0, n_terms)

    def f(s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        return 0.5 + 0.5 * (w * np.sin(2 * np.pi * s[..., None] / lam + ph)).sum(-1) / w.sum()

    return f


# --------------------------------------------------------------------------- containers

@dataclass
class Part:
    """Triangles of one kind in one chunk: ``tris`` (F, 3, 3) local coordinates, colours (F, 3)."""

    tris: np.ndarray
    color: np.ndarray
    tint: np.ndarray  # (F, 3) per-object random in [-1, 1]: season colour variation


@dataclass
class Chunk:
    """A stretch of scenery: ``parts`` in coordinates relative to ``origin``."""

    index: int
    s0: float
    s1: float
    origin: np.ndarray  # (3,)
    parts: dict[str, Part] = field(default_factory=dict)

    def triangle_count(self) -> int:
        return sum(len(p.tris) for p in self.parts.values())


class _Collector:
    """Accumulates instanced triangles per chunk and part, then concatenates once."""

    def __init__(self, chunk_of, n_chunks: int) -> None:
        self.chunk_of = chunk_of
        self.items: list[dict[str, list]] = [dict() for _ in range(n_chunks)]

    def add(self, part: str, s: np.ndarray, tris: np.ndarray, color: np.ndarray, tint: np.ndarray | None = None) -> None:
        """``tris`` (K, F, 3, 3) world coordinates of K objects at arc lengths ``s`` (K,);
        ``color`` (K, 3) or (K, F, 3); ``tint`` (K, 3) or None."""
        s = np.asarray(s, dtype=float).reshape(-1)
        if len(s) == 0:
            return
        k, f = tris.shape[:2]
        color = np.asarray(color, dtype=np.float32)
        if color.ndim == 1:
            color = np.broadcast_to(color, (k, 3))
        color = np.broadcast_to(color.reshape(k, -1, 3), (k, f, 3))
        tint = np.zeros((k, 3), np.float32) if tint is None else np.asarray(tint, np.float32)
        tint = np.broadcast_to(tint[:, None, :], (k, f, 3))
        idx = self.chunk_of(s)
        for c in np.unique(idx):
            sel = idx == c
            self.items[c].setdefault(part, []).append(
                (tris[sel].reshape(-1, 3, 3), color[sel].reshape(-1, 3), tint[sel].reshape(-1, 3)))

    def chunks(self, bounds: list[tuple[float, float]], origins: np.ndarray) -> list[Chunk]:
        out = []
        for i, parts in enumerate(self.items):
            ch = Chunk(i, bounds[i][0], bounds[i][1], origins[i])
            for name, lst in parts.items():
                tris = np.concatenate([a for a, _, _ in lst]) - origins[i]
                ch.parts[name] = Part(tris.astype(np.float32), np.concatenate([c for _, c, _ in lst]),
                                      np.concatenate([t for _, _, t in lst]))
            out.append(ch)
        return out


# --------------------------------------------------------------------------- the world

class World:
    """All static scenery of one route and seed, plus the parking slots for dynamic cars.

    Attributes:
        route: the :class:`~scenes.route.Route`.
        chunks: near scenery, ``chunk_length`` metres each.
        far_chunks: hills and skyline, coarser chunks drawn from farther away.
        lamps: ``(L, 3)`` world positions of the street lamps' light sources; ``lamp_s`` their s.
        parking: ``(P, 3)`` slots: s, lateral offset, side (+1 left, -1 right).
        ground_texture: ``(T, T, 3)`` uint8 brightness/tint pattern of the ground;
        ground_bounds: ``(x0, y0, x1, y1)`` of the ground quad it covers.
    """

    def __init__(self, route: Route, conf: dict[str, Any] | None = None, seed: int = 0) -> None:
        self.route = route
        self.conf = merge_config(conf)
        self.seed = int(seed)
        c = self.conf
        self.chunk_length = float(c["chunk_length"])
        s_lo, s_hi = route.extent
        self.s_min = s_lo
        self.n_chunks = int(np.ceil((s_hi - s_lo) / self.chunk_length))
        bounds = [(s_lo + i * self.chunk_length, s_lo + (i + 1) * self.chunk_length) for i in range(self.n_chunks)]
        mids = np.array([0.5 * (a + b) for a, b in bounds])
        origins = np.column_stack([route.position(mids), np.zeros(len(mids))])
        self._origins = origins
        self._bounds = bounds

        ss = np.random.SeedSequence([self.seed, 0x3021D])
        streams = {name: np.random.default_rng(child) for name, child in zip(
            ("road", "buildings", "trees", "hedges", "lamps", "poles", "fences", "signs", "parking", "far", "ground", "pool"),
            ss.spawn(12))}
        self._pool_rng = streams["pool"]
        self._pools: dict[str, list] = {}
        col = _Collector(self._chunk_index, self.n_chunks)
        self._occupied: dict[int, list[tuple[float, float, float, float]]] = {1: [], -1: []}
        self._road(col, streams["road"])
        self._buildings(col, streams["buildings"])
        self._fences(col, streams["fences"])
        self._trees(col, streams["trees"])
        self._hedges(col, streams["hedges"])
        self._shrubs(col, np.random.default_rng(np.random.SeedSequence([self.seed, 0x5A8B])))
        self._lamps(col, streams["lamps"])
        self._poles(col, streams["poles"])
        self._signs(col, streams["signs"])
        self._parking(streams["parking"])
        self._snowbanks(col, streams["road"])
        self.chunks = col.chunks(bounds, origins)
        self._far(streams["far"])
        self._ground(streams["ground"])

    # -- helpers --------------------------------------------------------------
    def _chunk_index(self, s: np.ndarray) -> np.ndarray:
        return np.clip(((np.asarray(s) - self.s_min) // self.chunk_length).astype(int), 0, self.n_chunks - 1)

    def _frame(self, s: np.ndarray, lateral: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
        xy = self.route.offset_position(s, lateral)
        z = np.broadcast_to(np.asarray(z, dtype=float), np.shape(s))
        return np.column_stack([xy, z])

    @property
    def road_half(self) -> float:
        return 0.5 * float(self.conf["road"]["width"])

    @property
    def kerb(self) -> float:
        """Lateral distance from the centre to the footpath's outer edge."""
        return self.road_half + float(self.conf["road"]["sidewalk"])

    def _design(self, kind: str, rng: np.random.Generator, draw) -> dict[str, Any]:
        """One design from ``draw(rng)``, or (a ``repetitiveness`` fraction of the time) one
        of the ``template_pool`` shared designs of this kind."""
        if kind not in self._pools:
            self._pools[kind] = [draw(self._pool_rng) for _ in range(int(self.conf["template_pool"]))]
        fresh = draw(rng)  # always drawn, so the stream does not depend on repetitiveness
        if rng.random() < float(self.conf["repetitiveness"]):
            return self._pools[kind][int(rng.integers(len(self._pools[kind])))]
        return fresh

    def _free(self, side: int, s: np.ndarray, lat: np.ndarray, pad: float) -> np.ndarray:
        """Mask of points (s, |lateral|) on ``side`` not inside a building footprint."""
        ok = np.ones(len(s), bool)
        for a, b, l0, l1 in self._occupied[side]:
            ok &= ~((s > a - pad) & (s < b + pad) & (lat > l0 - pad) & (lat < l1 + pad))
        return ok

    def _ribbons(self, sa: np.ndarray, sb: np.ndarray, lat0: float, lat1: float, z: float) -> np.ndarray:
        """One quad per segment [sa, sb] between lateral offsets (left positive), facing up;
        ``(K, 2, 3, 3)``."""
        k = len(sa)
        a = self._frame(sa, np.full(k, lat0), z)
        b = self._frame(sb, np.full(k, lat0), z)
        c = self._frame(sb, np.full(k, lat1), z)
        d = self._frame(sa, np.full(k, lat1), z)
        if lat1 < lat0:  # keep the face pointing up
            a, b, c, d = d, c, b, a
        return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1)

    def _strip(self, s0: float, s1: float, lat0: float, lat1: float, z: float, step: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """A ribbon along the route between lateral offsets, in ``step`` metre quads, + their s."""
        n = max(1, int(np.ceil((s1 - s0) / step)))
        ss = np.linspace(s0, s1, n + 1)
        return self._ribbons(ss[:-1], ss[1:], lat0, lat1, z), 0.5 * (ss[:-1] + ss[1:])

    # -- road -----------------------------------------------------------------
    def _road(self, col: _Collector, rng: np.random.Generator) -> None:
        r = self.conf["road"]
        s0, s1 = self.route.extent
        h = self.road_half
        kind = r["kind"]
        if kind == "rail":
            tri, sm = self._strip(s0, s1, -h, h, 0.06)
            col.add("ballast", sm, tri, [0.45, 0.42, 0.38])
            for lat in (-0.75, 0.75):
                for dl in (-0.04, 0.04):  # two faces of a thin rail: top and inner edge read as a line
                    tri, sm = self._strip(s0, s1, lat + dl, lat + dl + 0.08, 0.22)
                    col.add("marking", sm, tri, [0.72, 0.72, 0.75])
        else:
            asphalt = [0.30, 0.30, 0.31] if kind == "road" else [0.62, 0.60, 0.56]
            tri, sm = self._strip(s0, s1, -h, h, 0.05)
            # faint per-segment variation: patched asphalt, not a uniform sheet
            shade = 1.0 + 0.12 * rng.uniform(-1, 1, len(sm))[:, None] * np.ones(3)
            col.add("road", sm, tri, np.asarray(asphalt) * shade)
            if r["markings"] and kind == "road":
                dash, gap = 3.0, 6.0
                starts = np.arange(s0, s1 - dash, dash + gap)
                col.add("marking", starts + 0.5 * dash, self._ribbons(starts, starts + dash, -0.06, 0.06, 0.07), [0.92, 0.92, 0.88])
                for lat in (-h + 0.3, h - 0.3):
                    tri, sm = self._strip(s0, s1, lat - 0.06, lat + 0.06, 0.07)
                    col.add("marking", sm, tri, [0.92, 0.92, 0.88])
        sw = float(r["sidewalk"])
        if sw > 0:
            for side in (1, -1):
                tri, sm = self._strip(s0, s1, side * h, side * (h + sw), 0.14)
                col.add("sidewalk", sm, tri, [0.66, 0.65, 0.62])
        # a mown verge strip beyond the footpath gives the ground an edge near the road
        for side in (1, -1):
            tri, sm = self._strip(s0, s1, side * self.kerb, side * (self.kerb + 2.0), 0.03)
            # patchy grass: per-quad shade (snow hides it)
            shade = rng.uniform(0.75, 1.15, (len(sm), 1, 1)) * np.ones((1, 2, 3))
            col.add("verge", sm, tri, shade, tint=np.repeat(rng.uniform(-1, 1, (1, 3)), len(sm), 0))

    def _snowbanks(self, col: _Collector, rng: np.random.Generator) -> None:
        """Ridges of ploughed snow beside the way: painted only when there is snow."""
        s_lo, s_hi = self.route.extent
        step = 2.0
        ss = np.arange(s_lo, s_hi + step, step)
        for side in (1, -1):
            height = 0.25 + 0.75 * _smooth_noise(rng, scale=60.0)(ss)
            inner = self.kerb + 0.2
            width = 1.4 + 0.8 * _smooth_noise(rng, scale=80.0)(ss)
            rows = [(inner, 0.02 * height), (inner + 0.5 * width, height), (inner + width, 0.02 * height)]
            pts = [np.column_stack([self.route.offset_position(ss, side * np.broadcast_to(lat, ss.shape)), z]) for lat, z in rows]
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

    # -- buildings ------------------------------------------------------------
    def _building_design(self, rng: np.random.Generator) -> dict[str, Any]:
        b = self.conf["buildings"]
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

    def _buildings(self, col: _Collector, rng: np.random.Generator) -> None:
        b = self.conf["buildings"]
        if float(b["density"]) <= 0:
            return
        s_lo, s_hi = self.route.extent
        for side in (1, -1):
            dens = _smooth_noise(rng, scale=250.0)  # built-up and open stretches alternate
            s = s_lo + rng.uniform(0, 10)
            while s < s_hi - 5:
                if rng.random() < float(b["density"]) * (0.4 + 1.2 * dens(s)):
                    d = self._design("building", rng, self._building_design)
                    self._building(col, side, s, d, rng.uniform(*b["setback"]), rng)
                    s += d["length"] + rng.uniform(*b["gap"])
                else:
                    s += rng.uniform(*b["open"])

    def _building(self, col: _Collector, side: int, s0: float, d: dict[str, Any], setback: float,
                  rng: np.random.Generator) -> None:
        fh = float(self.conf["buildings"]["floor_height"])
        length, depth = d["length"], d["depth"]
        sc = s0 + 0.5 * length
        lat_in = self.kerb + setback
        height = d["floors"] * fh
        centre = self._frame(np.array([sc]), np.array([side * (lat_in + 0.5 * depth)]))[0]
        yaw = float(self.route.yaw(sc))
        self._occupied[side].append((s0, s0 + length, lat_in, lat_in + depth))
        sarr, yw = np.array([sc]), np.array([yaw])
        tm = _templates()
        col.add("wall", sarr, _place(tm["box_sides"], np.array([[length, depth, height]]), yw, centre[None]), d["wall"][None])
        top = (centre + [0, 0, height])[None]
        if d["gable"]:
            roof = _place(self._gable(length + 0.4, depth + 0.4, 0.35 * depth + 0.5), np.ones((1, 3)), yw, top)
            col.add("roof", sarr, roof, d["roof"][None])
        else:  # flat roof behind a low parapet
            col.add("roof", sarr, _place(tm["box_top"], np.array([[length, depth, 0.3]]), yw, top), d["roof"][None])
            col.add("wall", sarr, _place(tm["box_sides"], np.array([[length, depth, 0.3]]), yw, top), (d["wall"] * 0.8)[None])
        # windowed facades: the one facing the road and both ends (the back is never seen)
        t = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        towards_road = np.array([-np.sin(yaw), np.cos(yaw), 0.0]) * (-side)
        for k, (n_out, width, half) in enumerate([(towards_road, length, 0.5 * depth), (t, depth, 0.5 * length), (-t, depth, 0.5 * length)]):
            self._windows(col, sc, centre + n_out * (half + 0.04), n_out, width, d, fh, rng, front=k == 0)

    def _gable(self, length: float, depth: float, rise: float) -> np.ndarray:
        """A pitched roof (two slopes, two gable ends) with its ridge along x, outward winding."""
        L, D = 0.5 * length, 0.5 * depth
        a, b, c, e = [-L, -D, 0], [L, -D, 0], [L, D, 0], [-L, D, 0]
        r0, r1 = [-L, 0, rise], [L, 0, rise]
        return np.array([
            [a, b, r1], [a, r1, r0], [c, e, r0], [c, r0, r1], [b, c, r1], [e, a, r0],
        ], dtype=np.float64)

    def _windows(self, col: _Collector, sc: float, mid: np.ndarray, n_out: np.ndarray, width: float,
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
        quads = _quads(corner, wwv[:, None] * u[None], whv[:, None] * up[None])
        glass = d["glass"][None] * rng.uniform(0.7, 1.4, (k, 1))
        lit = rng.random(k) < 0.45  # the windows that are lit at night
        s = np.full(k, sc)
        col.add("window", s[~lit], quads[~lit], glass[~lit])
        col.add("window_lit", s[lit], quads[lit], glass[lit])

    # -- fences, trees, hedges -------------------------------------------------
    def _fences(self, col: _Collector, rng: np.random.Generator) -> None:
        f = self.conf["fences"]
        if float(f["prob"]) <= 0:
            return
        s_lo, s_hi = self.route.extent
        box = _templates()["box"]
        for side in (1, -1):
            s = s_lo + rng.uniform(0, 30)
            while s < s_hi - 10:
                length = rng.uniform(*f["length"])
                if rng.random() < float(f["prob"]):
                    lat = self.kerb + rng.uniform(*f["offset"])
                    color = np.array([0.50, 0.36, 0.24]) * rng.uniform(0.75, 1.3) if rng.random() < 0.6 else np.array([0.62, 0.63, 0.65]) * rng.uniform(0.8, 1.2)
                    h = float(f["height"]) * rng.uniform(0.7, 1.3)
                    spacing = rng.uniform(2.0, 3.2)
                    ps = np.arange(s, min(s + length, s_hi), spacing)
                    if len(ps) >= 2:
                        pos = self._frame(ps, np.full(len(ps), side * lat))
                        yaw = self.route.yaw(ps)
                        posts = _place(box, np.tile([0.12, 0.12, h], (len(ps), 1)), yaw, pos)
                        col.add("fence", ps, posts, color[None].repeat(len(ps), 0))
                        sm = 0.5 * (ps[1:] + ps[:-1])
                        for zr in (0.35 * h, 0.85 * h):
                            rp = self._frame(sm, np.full(len(sm), side * lat), zr)
                            seg = np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1)
                            rails = _place(box, np.column_stack([seg, np.full(len(sm), 0.05), np.full(len(sm), 0.09)]),
                                           self.route.yaw(sm), rp)
                            col.add("fence", sm, rails, color[None].repeat(len(sm), 0))
                s += length + rng.uniform(5, 60)

    def _tree_design(self, rng: np.random.Generator) -> dict[str, Any]:
        t = self.conf["trees"]
        h = rng.uniform(*t["height"])
        return {"height": h, "conifer": bool(rng.random() < float(t["conifer_prob"])),
                "crown": rng.uniform(0.25, 0.45) * h, "squash": rng.uniform(0.7, 1.1),
                "trunk": rng.uniform(0.12, 0.3), "bark": BARK * rng.uniform(0.7, 1.25)}

    def _trees(self, col: _Collector, rng: np.random.Generator) -> None:
        t = self.conf["trees"]
        dens = float(t["density"])
        if dens <= 0:
            return
        s_lo, s_hi = self.route.extent
        tm = _templates()
        for side in (1, -1):
            grove = _smooth_noise(rng, scale=150.0)
            n = rng.poisson(dens * (s_hi - s_lo) * 2.0)
            s = rng.uniform(s_lo, s_hi, n)
            clus = float(t["clustering"])
            p = (1 - clus) + clus * np.clip(2.0 * grove(s) - 0.5, 0, 1)
            s = s[rng.random(n) < 0.5 * p / max(1e-9, (1 - clus) + clus * 0.5)]
            # more trees near the road than far: lateral ~ lo + exponential
            lo, hi = t["lateral"]
            lat = self.kerb + lo + np.minimum(rng.exponential((hi - lo) / 2.5, len(s)), hi - lo)
            keep = self._free(side, s, lat, 1.5)
            s, lat = np.sort(s[keep]), lat[keep]
            designs = [self._design("tree", rng, self._tree_design) for _ in range(len(s))]
            if not len(s):
                continue
            h = np.array([d["height"] for d in designs])
            crown = np.array([d["crown"] for d in designs])
            squash = np.array([d["squash"] for d in designs])
            trunk = np.array([d["trunk"] for d in designs])
            bark = np.array([d["bark"] for d in designs])
            conifer = np.array([d["conifer"] for d in designs])
            base = self._frame(s, side * lat)
            yaw = rng.uniform(0, 2 * np.pi, len(s))
            tint = rng.uniform(-1, 1, (len(s), 3))
            dec, con = ~conifer, conifer
            # deciduous: trunk, a few bare branches (seen in winter), a canopy blob
            if dec.any():
                th = h[dec] - crown[dec]
                col.add("trunk", s[dec], _place(tm["cylinder"], np.column_stack([trunk[dec], trunk[dec], th + 0.6 * crown[dec]]), yaw[dec], base[dec]), bark[dec])
                nd = int(dec.sum())
                for k in range(5):  # limbs leaning out from the trunk: hidden in leaf, bare in winter
                    ang = yaw[dec] + k * 2.4 + rng.uniform(-0.3, 0.3, nd)
                    z0 = th * rng.uniform(0.65, 1.0, nd)
                    bpos = base[dec] + np.column_stack([np.zeros((nd, 2)), z0])
                    br = _place(tm["cone"], np.column_stack([0.45 * trunk[dec], 0.45 * trunk[dec], crown[dec] * rng.uniform(0.9, 1.5, nd)]),
                                ang, bpos, tilt=rng.uniform(0.45, 0.9, nd))
                    col.add("branch", s[dec], br, bark[dec])
                cpos = base[dec] + np.column_stack([np.zeros((nd, 2)), th + crown[dec] * squash[dec]])
                can = _place(tm["sphere"], np.column_stack([crown[dec], crown[dec] * rng.uniform(0.8, 1.2, nd), crown[dec] * squash[dec]]), yaw[dec], cpos)
                # per-face shading: the fine texture of leaves, gone with them in winter
                leaf = rng.uniform(0.65, 1.3, (nd, can.shape[1], 1)) * np.ones((1, 1, 3))
                col.add("canopy", s[dec], can, leaf, tint=tint[dec])
            if con.any():
                col.add("trunk", s[con], _place(tm["cylinder"], np.column_stack([trunk[con], trunk[con], 0.3 * h[con]]), yaw[con], base[con]), bark[con])
                green = CONIFER * (1 + 0.2 * tint[con])
                for k, (z0, r, hh) in enumerate([(0.2, 0.32, 0.55), (0.45, 0.24, 0.4), (0.68, 0.15, 0.32)]):
                    pos = base[con] + np.column_stack([np.zeros((con.sum(), 2)), z0 * h[con]])
                    cone = _place(tm["cone"], np.column_stack([r * h[con], r * h[con], hh * h[con]]), yaw[con], pos)
                    col.add("conifer", s[con], cone, green)

    def _shrubs(self, col: _Collector, rng: np.random.Generator) -> None:
        sc = self.conf["shrubs"]
        dens = float(sc["density"])
        if dens <= 0:
            return
        s_lo, s_hi = self.route.extent
        for side in (1, -1):
            patch = _smooth_noise(rng, scale=40.0)
            n = rng.poisson(dens * (s_hi - s_lo) * 2.0)
            s = rng.uniform(s_lo, s_hi, n)
            s = s[rng.random(n) < patch(s)]  # thickets and gaps
            lo, hi = sc["lateral"]
            lat = self.kerb + lo + rng.exponential((hi - lo) / 3.0, len(s)).clip(0, hi - lo)
            keep = self._free(side, s, lat, 0.5)
            s, lat = s[keep], lat[keep]
            k = len(s)
            if k == 0:
                continue
            r = rng.uniform(*sc["size"], k)
            pos = self._frame(s, side * lat, 0.3 * r)
            blob = _place(_templates()["blob"], np.column_stack([r, r * rng.uniform(0.7, 1.3, k), r * rng.uniform(0.6, 1.0, k)]),
                          rng.uniform(0, 2 * np.pi, k), pos)
            leaf = rng.uniform(0.6, 1.3, (k, blob.shape[1], 1)) * np.ones((1, 1, 3))
            col.add("shrub", s, blob, leaf, tint=rng.uniform(-1, 1, (k, 3)))

    def _hedges(self, col: _Collector, rng: np.random.Generator) -> None:
        hcfg = self.conf["hedges"]
        s_lo, s_hi = self.route.extent
        for side in (1, -1):
            n = rng.poisson(float(hcfg["density"]) * (s_hi - s_lo))
            if n == 0:
                continue
            s = np.sort(rng.uniform(s_lo, s_hi, n))
            length = rng.uniform(*hcfg["length"], n)
            lat = self.kerb + rng.uniform(0.5, 4.0, n)
            keep = self._free(side, s, lat, 1.0)
            s, length, lat = s[keep], length[keep], lat[keep]
            hh = rng.uniform(*hcfg["height"], len(s))
            pos = self._frame(s, side * lat)
            boxes = _place(_templates()["box"], np.column_stack([length, rng.uniform(0.8, 1.6, len(s)), hh]), self.route.yaw(s), pos)
            col.add("hedge", s, boxes, np.ones((len(s), 3)), tint=rng.uniform(-1, 1, (len(s), 3)))

    # -- lamps, poles, signs --------------------------------------------------
    def _lamps(self, col: _Collector, rng: np.random.Generator) -> None:
        lc = self.conf["lamps"]
        spacing = float(lc["spacing"])
        self.lamps = np.zeros((0, 3))
        self.lamp_s = np.zeros(0)
        if spacing <= 0 or lc["side"] == "none":
            return
        s_lo, s_hi = self.route.extent
        s = np.arange(s_lo + rng.uniform(0, spacing), s_hi, spacing) + rng.uniform(-0.1, 0.1, 1) * spacing
        n = len(s)
        sides = {"left": np.ones(n), "right": -np.ones(n), "alternate": np.where(np.arange(n) % 2 == 0, 1.0, -1.0)}
        if lc["side"] == "both":
            s = np.concatenate([s, s])
            side = np.concatenate([np.ones(n), -np.ones(n)])
        else:
            side = sides[lc["side"]]
        lat = self.road_half + float(lc["offset"])
        h = float(lc["height"]) * rng.uniform(0.95, 1.05, len(s))
        base = self._frame(s, side * lat)
        yaw = self.route.yaw(s)
        tm = _templates()
        col.add("lamp_post", s, _place(tm["cylinder"], np.column_stack([np.full(len(s), 0.09), np.full(len(s), 0.09), h]), yaw, base), [0.45, 0.46, 0.47])
        arm_len = 1.6
        inward = -side  # arm reaches over the road
        nrm = np.column_stack([-np.sin(yaw), np.cos(yaw), np.zeros(len(s))])
        arm_pos = base + nrm * (inward * arm_len / 2)[:, None] + np.column_stack([np.zeros((len(s), 2)), h - 0.1])
        col.add("lamp_post", s, _place(tm["box"], np.column_stack([np.full(len(s), 0.08), np.full(len(s), arm_len), np.full(len(s), 0.08)]), yaw, arm_pos), [0.45, 0.46, 0.47])
        head_pos = base + nrm * (inward * arm_len)[:, None] + np.column_stack([np.zeros((len(s), 2)), h - 0.3])
        col.add("lamp_head", s, _place(tm["box"], np.column_stack([np.full(len(s), 0.6), np.full(len(s), 0.3), np.full(len(s), 0.2)]), yaw, head_pos), [0.95, 0.92, 0.80])
        order = np.argsort(s, kind="stable")
        self.lamps = (head_pos - [0, 0, 0.1])[order]
        self.lamp_s = s[order]

    def _poles(self, col: _Collector, rng: np.random.Generator) -> None:
        pc = self.conf["poles"]
        spacing = float(pc["spacing"])
        if spacing <= 0:
            return
        s_lo, s_hi = self.route.extent
        s = np.arange(s_lo + rng.uniform(0, spacing), s_hi, spacing) + rng.normal(0, 0.08 * spacing, 1)
        s = s + rng.normal(0, 0.05 * spacing, len(s))
        side = {"left": 1.0, "right": -1.0}.get(pc["side"], 1.0)
        lat = self.road_half + float(pc["offset"])
        h = float(pc["height"]) * rng.uniform(0.9, 1.1, len(s))
        base = self._frame(s, np.full(len(s), side * lat))
        yaw = self.route.yaw(s)
        tm = _templates()
        n = len(s)
        if pc["kind"] == "catenary":
            col.add("pole", s, _place(tm["box"], np.column_stack([np.full(n, 0.3), np.full(n, 0.3), h]), yaw, base), [0.55, 0.56, 0.58])
            nrm = np.column_stack([-np.sin(yaw), np.cos(yaw), np.zeros(n)])
            arm = base + nrm * (-side * lat * 0.5) + np.column_stack([np.zeros((n, 2)), h - 0.6])
            col.add("pole", s, _place(tm["box"], np.column_stack([np.full(n, 0.12), np.full(n, lat + 0.4), np.full(n, 0.15)]), yaw, arm), [0.55, 0.56, 0.58])
        else:
            col.add("pole", s, _place(tm["cylinder"], np.column_stack([np.full(n, 0.13), np.full(n, 0.13), h]), yaw, base), [0.45, 0.35, 0.25])
            cross = base + np.column_stack([np.zeros((n, 2)), h - 0.7])
            col.add("pole", s, _place(tm["box"], np.column_stack([np.full(n, 0.12), np.full(n, 1.8), np.full(n, 0.12)]), yaw, cross), [0.45, 0.35, 0.25])

    def _signs(self, col: _Collector, rng: np.random.Generator) -> None:
        spacing = float(self.conf["signs"]["spacing"])
        if spacing <= 0:
            return
        s_lo, s_hi = self.route.extent
        n = rng.poisson((s_hi - s_lo) / spacing)
        s = np.sort(rng.uniform(s_lo, s_hi, n))
        side = np.where(rng.random(n) < 0.5, 1.0, -1.0)
        lat = self.road_half + rng.uniform(0.3, 1.5, n)

        def design(r: np.random.Generator) -> dict[str, Any]:
            return {"w": r.uniform(0.5, 2.2), "h": r.uniform(0.5, 1.4), "post": r.uniform(1.8, 2.8),
                    "color": SIGN_COLORS[r.integers(len(SIGN_COLORS))] * r.uniform(0.8, 1.2)}

        ds = [self._design("sign", rng, design) for _ in range(n)]
        if n == 0:
            return
        w = np.array([d["w"] for d in ds])
        h = np.array([d["h"] for d in ds])
        post = np.array([d["post"] for d in ds])
        color = np.array([d["color"] for d in ds])
        base = self._frame(s, side * lat)
        yaw = self.route.yaw(s) + rng.normal(0, 0.15, n)
        tm = _templates()
        col.add("pole", s, _place(tm["cylinder"], np.column_stack([np.full(n, 0.05), np.full(n, 0.05), post]), yaw, base), [0.6, 0.6, 0.62])
        plate = base + np.column_stack([np.zeros((n, 2)), post])
        # plate faces the traffic: thin along the direction of travel
        col.add("sign", s, _place(tm["box"], np.column_stack([np.full(n, 0.06), w, h]), yaw, plate), color)
        # a contrasting inner panel on the side facing the traffic
        inner = plate - 0.035 * np.column_stack([np.cos(yaw), np.sin(yaw), np.zeros(n)]) + np.column_stack([np.zeros((n, 2)), 0.25 * h])
        col.add("sign", s, _place(tm["box"], np.column_stack([np.full(n, 0.01), w * 0.7, h * 0.5]), yaw, inner), np.clip(1.15 - color, 0.05, 1.0))

    # -- parking slots (cars are dynamic: see paint_dynamic) ------------------
    def _parking(self, rng: np.random.Generator) -> None:
        pc = self.conf["parking"]
        slots = []
        if float(pc["prob"]) > 0 and self.conf["road"]["kind"] == "road":
            s_lo, s_hi = self.route.extent
            slot = float(pc["slot"])
            for side in (1, -1):
                s = s_lo + rng.uniform(0, 20)
                while s < s_hi - 10:
                    length = rng.uniform(*pc["stretch"])
                    if rng.random() < float(pc["prob"]):
                        for a in np.arange(s, min(s + length, s_hi) - slot, slot):
                            slots.append((a + 0.5 * slot, side * (self.road_half - 1.05), side))
                    s += length + rng.uniform(10, 50)
        self.parking = np.array(slots, dtype=float).reshape(-1, 3)
        if len(self.parking):
            self.parking = self.parking[np.argsort(self.parking[:, 0], kind="stable")]

    # -- far field --------------------------------------------------------------
    def _far(self, rng: np.random.Generator) -> None:
        fc = self.conf["far_field"]
        s_lo, s_hi = self.route.extent
        far_len = 200.0
        n = int(np.ceil((s_hi - s_lo) / far_len))
        bounds = [(s_lo + i * far_len, s_lo + (i + 1) * far_len) for i in range(n)]
        mids = np.array([0.5 * (a + b) for a, b in bounds])
        origins = np.column_stack([self.route.position(mids), np.zeros(n)])
        self._far_len = far_len

        def chunk_of(s):
            return np.clip(((np.asarray(s) - s_lo) // far_len).astype(int), 0, n - 1)

        col = _Collector(chunk_of, n)
        if fc["hills"]:
            step = 25.0
            ss = np.arange(s_lo - 200, s_hi + 200 + step, step)
            d0, d1 = fc["hill_distance"]
            for side in (1, -1):
                ridge = _smooth_noise(rng, n_terms=5, scale=500.0)
                ridge2 = _smooth_noise(rng, n_terms=5, scale=300.0)
                hmin, hmax = fc["hill_height"]
                rows = [
                    (d0 * np.ones_like(ss), np.zeros_like(ss)),
                    (d0 + (d1 - d0) * (0.25 + 0.2 * ridge2(ss)), hmin + (hmax - hmin) * 0.6 * ridge2(ss) ** 2),
                    (d0 + (d1 - d0) * (0.6 + 0.2 * ridge(ss)), hmin + (hmax - hmin) * ridge(ss) ** 1.5),
                    (d1 * 1.3 * np.ones_like(ss), 0.3 * hmin * np.ones_like(ss)),
                ]
                pts = [self._frame(ss, side * d, z) for d, z in rows]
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
                pos = self._frame(s, side * lat)
                w = rng.uniform(15, 40, (n_t, 2))
                tw = _place(_templates()["box"], np.column_stack([w, hh]), rng.uniform(0, np.pi, n_t), pos)
                grey = rng.uniform(0.55, 0.85, (n_t, 1)) * np.array([[1.0, 1.0, 1.04]])
                col.add("far_building", s, tw, grey)
        self.far_chunks = col.chunks(bounds, origins)

    # -- ground -----------------------------------------------------------------
    def _ground(self, rng: np.random.Generator) -> None:
        import cv2

        pts = np.concatenate([self.route.position(np.linspace(*self.route.extent, 200))])
        pad = float(self.conf["far_field"]["hill_distance"][1]) * 1.6 + 300.0
        x0, y0 = pts.min(0) - pad
        x1, y1 = pts.max(0) + pad
        self.ground_bounds = (float(x0), float(y0), float(x1), float(y1))
        size = int(self.conf["ground"]["texture"])
        tex = np.ones((size, size, 3), np.float32)
        fields = float(self.conf["ground"]["fields"])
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
        self.ground_texture = np.clip(255 * (np.clip(tex, 0, 1.25) / 1.25) ** (1 / 2.2), 0, 255).astype(np.uint8)

    # -- queries ----------------------------------------------------------------
    def chunks_near(self, s: float) -> list[int]:
        """Indices of the chunks to draw for a camera at arc length ``s``."""
        a = s - float(self.conf["behind"])
        b = s + float(self.conf["view_distance"])
        return [c.index for c in self.chunks if c.s1 > a and c.s0 < b]

    def far_chunks_near(self, s: float) -> list[int]:
        a = s - 300.0
        b = s + float(self.conf["far_view"])
        return [c.index for c in self.far_chunks if c.s1 > a and c.s0 < b]

    def triangle_count(self) -> int:
        return sum(c.triangle_count() for c in self.chunks) + sum(c.triangle_count() for c in self.far_chunks)

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, **copy.deepcopy(self.conf)}

    # -- painting under a condition ---------------------------------------------
    def cars(self, cond: dict[str, Any], seed: int) -> list[Chunk]:
        """Parked cars of a condition, chunked like the scenery.

        Which slots are taken and how far each car stands from its slot centre come
        from ``cond["dynamic_seed"]`` (keyed by the dataset ``seed``), so runs with
        the same condition park the same cars and runs with another seed do not.
        """
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA75, int(cond["dynamic_seed"])]))
        col = _Collector(self._chunk_index, self.n_chunks)
        slots = self.parking
        n = len(slots)
        if n:
            taken = rng.random(n) < float(cond["parked_cars"])
            shift = rng.uniform(-1, 1, n) * float(cond["car_shift"])
            color = CAR_COLORS[rng.integers(len(CAR_COLORS), size=n)] * rng.uniform(0.85, 1.15, (n, 1))
            length = rng.uniform(3.8, 4.8, n)
            tall = rng.random(n) < 0.25  # vans and SUVs
            sl = slots[taken]
            s = sl[:, 0] + shift[taken]
            k = len(s)
            if k:
                pos = self._frame(s, sl[:, 1], 0.25)
                yaw = self.route.yaw(s)
                L, T = length[taken], tall[taken]
                body = _place(_templates()["box"], np.column_stack([L, np.full(k, 1.8), np.where(T, 1.3, 0.8)]), yaw, pos)
                col.add("car", s, body, color[taken])
                cab_z = pos + np.column_stack([np.zeros((k, 2)), np.where(T, 1.3, 0.8)])
                cab = _place(_templates()["box"], np.column_stack([L * np.where(T, 0.8, 0.55), np.full(k, 1.6), np.where(T, 0.55, 0.6)]), yaw, cab_z)
                col.add("car_glass", s, cab, np.tile([0.18, 0.20, 0.24], (k, 1)))
                wheels = pos + np.column_stack([np.zeros((k, 2)), np.full(k, -0.25)])
                col.add("car_glass", s, _place(_templates()["box"], np.column_stack([L * 0.9, np.full(k, 1.7), np.full(k, 0.3)]), yaw, wheels), np.tile([0.08, 0.08, 0.08], (k, 1)))
        return col.chunks(self._bounds, self._origins)


def paint(parts: dict[str, Part], cond: dict[str, Any]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Colour a chunk's parts under a condition.

    Returns ``{"lit": (tris, colors), "emissive": (tris, colors)}`` with flat arrays
    (F, 3, 3) and (F, 3) linear RGB (lit albedo converted from the sRGB the world uses); ``"emissive"`` holds lamp heads and lit windows
    when the condition switches them on, otherwise they are ordinary lit faces.
    """
    lit_t, lit_c, em_t, em_c = [], [], [], []
    snow = float(cond["snow"])
    foliage = float(cond["foliage"])
    fol = np.asarray(cond["foliage_color"], np.float32)
    grass = np.asarray(cond["grass_color"], np.float32)
    var = float(cond["foliage_variation"])
    night_light = bool(cond["lamps_on"])
    window_light = float(cond["window_light"])
    for name, p in parts.items():
        tris, color = p.tris, p.color.astype(np.float32)
        if name == "snowbank":
            if snow <= 0:
                continue
            # banks grow with the snow: scale their height
            tris = tris.copy()
            tris[..., 2] *= snow
        if name == "shrub":
            if snow >= 0.5:
                continue  # buried
            base = fol if foliage > 0 else np.array([0.36, 0.30, 0.24], np.float32)  # bare twigs
            color = base[None] * np.clip(1 + var * p.tint, 0.2, 2.0) * color
        if name == "canopy":
            if foliage <= 0:
                continue
            if foliage < 1:
                # thinner canopies: shrink each blob towards its centre
                cen = tris.mean(axis=1, keepdims=True)
                tris = cen + (tris - cen) * (0.55 + 0.45 * foliage)
            color = fol[None] * np.clip(1 + var * p.tint, 0.2, 2.0) * color
        elif name == "hedge":
            base = fol if foliage > 0 else np.array([0.30, 0.32, 0.20], np.float32)
            color = base[None] * np.clip(1 + 0.2 * p.tint, 0.3, 2.0)
        elif name in ("verge", "hill"):
            color = grass[None] * np.clip(color * (1 + 0.15 * p.tint), 0.2, 2.0)
            if name == "hill" and snow == 0:
                # distant slopes are wooded: darker than the grass at one's feet
                color = color * 0.7
        if snow > 0 and name in SNOW_COVER:
            nz = face_normals(tris)[:, 2]
            # snow settles on faces turned up; needles hold it even on steep cone faces
            lo = 0.25 if name == "conifer" else 0.55
            w = (snow * SNOW_COVER[name] * np.clip((np.abs(nz) - lo) / 0.3, 0, 1))[:, None]
            if name in ("wall", "far_building"):
                w = w * (nz[:, None] > 0)
            color = color * (1 - w) + SNOW_COLOR[None] * w
        if name == "lamp_head" and night_light:
            em_t.append(tris)
            em_c.append(np.broadcast_to(np.array([1.0, 0.92, 0.75], np.float32), (len(tris), 3)))
            continue
        if name == "window_lit" and window_light > 0:
            em_t.append(tris)
            em_c.append(np.broadcast_to(np.array([1.0, 0.85, 0.6], np.float32) * window_light, (len(tris), 3)))
            continue
        lit_t.append(tris)
        # sRGB albedo -> linear: pyrender multiplies vertex colours into linear light
        lit_c.append(np.clip(np.asarray(color, np.float32), 0, 1) ** 2.2)
    out = {}
    if lit_t:
        out["lit"] = (np.concatenate(lit_t), np.concatenate(lit_c))
    if em_t:
        out["emissive"] = (np.concatenate(em_t), np.concatenate(em_c))
    return out
