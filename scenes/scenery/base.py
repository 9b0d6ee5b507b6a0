"""What every kind of scenery is built with: unit shapes, instancing, chunks, and the site.

Shapes are trimesh primitives (:func:`templates`), instanced with numpy: every kind of
object is placed in one vectorised transform of its template (:func:`place`), never
triangle by triangle. A :class:`Collector` gathers the instanced triangles per chunk and
*part* (wall, window, canopy, ...); :class:`Site` is what the builders of
:mod:`scenes.scenery` place things on: the route's frame, free ground, ribbons along the
way, and the pool of shared designs that ``repetitiveness`` draws from.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

# Colours are sRGB in [0, 1], as one would pick them; paint() converts to linear for lighting.
SNOW_COLOR = np.array([0.94, 0.95, 0.97], dtype=np.float32)


@lru_cache(maxsize=None)
def templates() -> dict[str, np.ndarray]:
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


def place(tmpl: np.ndarray, scale: np.ndarray, yaw: np.ndarray, pos: np.ndarray,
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


def quad_faces(p0: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Quads with corner ``p0`` and edges ``u``, ``v`` (each ``(K, 3)``) as ``(K, 2, 3, 3)``.

    Front face (counter-clockwise) is the ``u x v`` side.
    """
    a, b, c, d = p0, p0 + u, p0 + u + v, p0 + v
    return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1)


def face_normals(tris: np.ndarray) -> np.ndarray:
    """Unit normals of ``(F, 3, 3)`` triangles (zero-area ones get a zero normal)."""
    n = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    return n / np.where(ln > 0, ln, 1.0)


def smooth_noise(rng: np.random.Generator, n_terms: int = 4, scale: float = 200.0):
    """A seeded smooth function of s in [0, 1]: a few sinusoids of random wavelength."""
    lam = rng.uniform(0.3, 1.5, n_terms) * scale
    ph = rng.uniform(0, 2 * np.pi, n_terms)
    w = rng.uniform(0.5, 1.0, n_terms)

    def f(s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, dtype=float)
        return 0.5 + 0.5 * (w * np.sin(2 * np.pi * s[..., None] / lam + ph)).sum(-1) / w.sum()

    return f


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


class Collector:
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


class Site:
    """The route a world is built along, and the helpers its scenery builders share.

    Subclassed by :class:`scenes.world.World`, which sets ``route``, ``conf``, ``s_min``,
    ``chunk_length``, ``n_chunks``, ``_pool_rng``, ``_pools`` and ``_occupied``.
    """

    route: Any
    conf: dict[str, Any]

    def chunk_index(self, s: np.ndarray) -> np.ndarray:
        return np.clip(((np.asarray(s) - self.s_min) // self.chunk_length).astype(int), 0, self.n_chunks - 1)

    def frame(self, s: np.ndarray, lateral: np.ndarray, z: np.ndarray | float = 0.0) -> np.ndarray:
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

    def design(self, kind: str, rng: np.random.Generator, draw) -> dict[str, Any]:
        """One design from ``draw(rng)``, or (a ``repetitiveness`` fraction of the time) one
        of the ``template_pool`` shared designs of this kind."""
        if kind not in self._pools:
            self._pools[kind] = [draw(self._pool_rng) for _ in range(int(self.conf["template_pool"]))]
        fresh = draw(rng)  # always drawn, so the stream does not depend on repetitiveness
        if rng.random() < float(self.conf["repetitiveness"]):
            return self._pools[kind][int(rng.integers(len(self._pools[kind])))]
        return fresh

    def free(self, side: int, s: np.ndarray, lat: np.ndarray, pad: float) -> np.ndarray:
        """Mask of points (s, |lateral|) on ``side`` not inside a building footprint."""
        ok = np.ones(len(s), bool)
        for a, b, l0, l1 in self._occupied[side]:
            ok &= ~((s > a - pad) & (s < b + pad) & (lat > l0 - pad) & (lat < l1 + pad))
        return ok

    def ribbons(self, sa: np.ndarray, sb: np.ndarray, lat0: float, lat1: float, z: float) -> np.ndarray:
        """One quad per segment [sa, sb] between lateral offsets (left positive), facing up;
        ``(K, 2, 3, 3)``."""
        k = len(sa)
        a = self.frame(sa, np.full(k, lat0), z)
        b = self.frame(sb, np.full(k, lat0), z)
        c = self.frame(sb, np.full(k, lat1), z)
        d = self.frame(sa, np.full(k, lat1), z)
        if lat1 < lat0:  # keep the face pointing up
            a, b, c, d = d, c, b, a
        return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1)

    def strip(self, s0: float, s1: float, lat0: float, lat1: float, z: float, step: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
        """A ribbon along the route between lateral offsets, in ``step`` metre quads, + their s."""
        n = max(1, int(np.ceil((s1 - s0) / step)))
        ss = np.linspace(s0, s1, n + 1)
        return self.ribbons(ss[:-1], ss[1:], lat0, lat1, z), 0.5 * (ss[:-1] + ss[1:])
