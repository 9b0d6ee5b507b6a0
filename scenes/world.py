"""The world: scenery placed along the route from a seed.

Ground and road, buildings with windowed facades, trees (trunk + canopy, or conifers),
hedges, poles and street lamps, fences, signs, parking slots for the cars a condition
parks, and a far field of hills and/or a skyline: one module per kind in
:mod:`scenes.scenery`, run in the order of its registry (:data:`scenes.scenery.NEAR`,
:data:`scenes.scenery.FAR`). Shapes are trimesh primitives
(:func:`scenes.scenery.base.templates`), instanced with numpy: every kind of object is
placed in one vectorised transform of its template, never triangle by triangle.

The scenery is cut into chunks of ``chunk_length`` metres of route. A chunk holds, per
*part* (wall, window, canopy, ...), flat-shaded triangles in chunk-local coordinates and
their base colours. A condition paints the parts (:func:`paint`: foliage by
season, snow on upward faces, lit windows and lamp heads at night) and the renderer
turns each painted chunk into one pyrender mesh with one primitive per material, so a
frame costs a handful of draw calls whatever the route length.

Nothing repeats along the route unless asked: every building, tree and sign draws its
own sizes and colours. ``repetitiveness`` is the fraction of objects drawn instead
from a small pool of ``template_pool`` shared designs, the knob for perceptual aliasing.
"""
from __future__ import annotations

import copy
from typing import Any, Mapping

import numpy as np

from .frozen import Frozen
from .route import Route
from .scenery import FAR, NEAR, SHRUB_STREAM_KEY, STREAMS
from .scenery import cars as parked_cars
from .scenery.base import SNOW_COLOR, Chunk, Collector, Part, Site, face_normals
from .scenery.buildings import WALL_PALETTES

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


# --------------------------------------------------------------------------- the world


class World(Site):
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

    def __init__(self, route: Route, conf: Mapping[str, Any] | None = None, seed: int = 0) -> None:
        self.route = route
        # a plan's world config is merged and checked already (scenes.plan): not again
        self.conf = conf if isinstance(conf, Frozen) else merge_config(conf)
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
        streams = {name: np.random.default_rng(child) for name, child in zip(STREAMS, ss.spawn(len(STREAMS)))}
        self._pool_rng = streams["pool"]
        self._pools: dict[str, list] = {}
        col = Collector(self.chunk_index, self.n_chunks)
        self._occupied: dict[int, list[tuple[float, float, float, float]]] = {1: [], -1: []}
        for kind in NEAR:
            rng = streams[kind.stream] if kind.stream else np.random.default_rng(
                np.random.SeedSequence([self.seed, SHRUB_STREAM_KEY]))
            kind.build(self, col, rng)
        self.chunks = col.chunks(bounds, origins)
        for kind in FAR:
            kind.build(self, streams[kind.stream])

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
        return {"seed": self.seed, **copy.deepcopy(dict(self.conf))}

    def cars(self, cond: dict[str, Any], seed: int) -> list[Chunk]:
        """Parked cars of a condition, chunked like the scenery (:func:`scenes.scenery.cars.parked`)."""
        return parked_cars.parked(self, cond, seed)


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


__all__ = ["WORLD_DEFAULTS", "WorldError", "World", "Chunk", "Part", "default_config", "merge_config", "paint",
           "face_normals", "SNOW_COLOR", "SNOW_COVER", "EMISSIVE_PARTS", "SEASON_PARTS", "WALL_PALETTES"]
