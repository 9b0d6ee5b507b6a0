"""Headless rendering with pyrender's OffscreenRenderer on EGL (Mesa's software rasteriser).

One :class:`pyrender.OffscreenRenderer` per process and frame size (:func:`offscreen`),
reused across frames and scenes. A :class:`SceneRenderer` holds the pyrender scene of one
world under one condition seen by one camera: each scenery chunk becomes one mesh node
(one primitive per material) whose visibility is switched per frame, so only the chunks
near the camera are drawn.

Per frame: the sky is a vertical gradient drawn where the depth buffer is empty; fog and
aerial haze blend each pixel towards the fog colour by ``1 - exp(-density * depth)``; at
night the street lamps nearest the camera become spot and point lights (pyrender allows
at most 4 of each kind; the headlight takes one spot) and the camera carries a headlight.

pyrender is imported lazily, after ``PYOPENGL_PLATFORM=egl`` is set and numpy 2's
missing ``np.infty`` is restored, so importing this module is cheap.
"""
from __future__ import annotations

import os
from typing import Any

import numpy as np

from . import camera as camera_mod
from .conditions import fog_color
from .frozen import Frozen
from .world import World, face_normals, paint

RENDER_DEFAULTS: dict[str, Any] = {
    # Multisample anti-aliasing samples (pyrender hard-codes 4). Mesa's software
    # rasteriser spends about half its time on 4x MSAA at 320x240, so it is off by default.
    "msaa": 0,
    "lamp_spots": 3,  # nearest lamps drawn as spot lights (with the headlight: <= 4 spots)
    "lamp_points": 2,  # next nearest as point lights (<= 4); each light costs every pixel
    "lamp_spot_intensity": 160.0,  # pyrender units: radiance = intensity / distance^2
    "lamp_point_intensity": 45.0,
    "headlight_intensity": 500.0,
    "headlight_cone_deg": 28.0,
    "emissive": 1.6,  # glow of lamp heads and lit windows (pyrender squares this factor)
    "sky_gradient_deg": 35.0,  # elevation over which the sky goes from horizon to zenith colour
}

MAX_LIGHTS = 4  # pyrender's limit per kind of light
# floats, not ints: pyrender reads an integer colour as 0-255 bytes
_WHITE = np.ones(4, dtype=np.float64)

_OFFSCREEN: dict[tuple[int, int, int], Any] = {}
_MSAA = {"samples": 4}  # read when a renderer's framebuffer is first created


def _pyrender():
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    if not hasattr(np, "infty"):
        np.infty = np.inf  # pyrender 0.1.45 still uses it; numpy 2 removed it
    import pyrender
    import pyrender.renderer as prr

    if not getattr(prr, "_placematch_msaa", False):
        # pyrender has no option for its sample count; wrap the one GL call that sets it
        original = prr.glRenderbufferStorageMultisample

        def storage(target, samples, fmt, width, height):
            return original(target, int(_MSAA["samples"]), fmt, width, height)

        prr.glRenderbufferStorageMultisample = storage
        prr._placematch_msaa = True
    return pyrender


def offscreen(size: tuple[int, int], msaa: int = 0):
    """The process's OffscreenRenderer for ``size = (W, H)`` and MSAA samples, created once
    and reused across frames and scenes (creating and dropping EGL contexts is slow and
    fails after the first one is released)."""
    key = (int(size[0]), int(size[1]), int(msaa))
    if key not in _OFFSCREEN:
        pr = _pyrender()
        _OFFSCREEN[key] = pr.OffscreenRenderer(viewport_width=key[0], viewport_height=key[1])
    _MSAA["samples"] = key[2]
    return _OFFSCREEN[key]


def gl_renderer_name() -> str:
    """The OpenGL renderer string of the current context (e.g. ``llvmpipe (LLVM 15...)``)."""
    try:
        from OpenGL import GL

        name = GL.glGetString(GL.GL_RENDERER)
        return name.decode() if isinstance(name, bytes) else str(name)
    except Exception:  # no context yet
        return "unknown"


def _ordered_scene_class():
    pr = _pyrender()

    class OrderedScene(pr.Scene):
        """A Scene whose nodes iterate in name order, not set order.

        pyrender keeps nodes in Python sets, whose order follows memory addresses and so
        differs between processes; draw order (ties in depth) and the order lights are
        summed in (float rounding) would follow it. Sorting makes frames byte-identical
        across processes.
        """

        @property
        def mesh_nodes(self):
            return sorted(self._mesh_nodes, key=lambda n: n.name)

        @property
        def light_nodes(self):
            nodes = self._point_light_nodes | self._spot_light_nodes | self._directional_light_nodes
            return sorted(nodes, key=lambda n: n.name)

    return OrderedScene


def _primitive(pr, tris: np.ndarray, colors: np.ndarray, material, origin: np.ndarray) -> Any:
    """One flat-shaded, vertex-coloured primitive in world coordinates (chunk tris + origin)."""
    tris = np.ascontiguousarray(tris + np.asarray(origin, np.float32), dtype=np.float32)
    n = len(tris)
    normals = np.repeat(face_normals(tris).astype(np.float32), 3, axis=0)
    rgba = np.ones((n * 3, 4), np.float32)
    rgba[:, :3] = np.repeat(np.clip(colors, 0, 1).astype(np.float32), 3, axis=0)
    return pr.Primitive(positions=tris.reshape(-1, 3), normals=normals, color_0=rgba, material=material)


def _rgb(c) -> np.ndarray:
    return np.clip(np.asarray(c, dtype=np.float32), 0, 1)


class SceneRenderer:
    """Renders one world under one condition through one camera at one frame size.

    Args:
        world: the scenery.
        cond: a resolved condition (:func:`scenes.conditions.resolve_condition`).
        camera: a resolved camera config (:func:`scenes.camera.resolve_camera`).
        size: ``(W, H)`` in pixels.
        seed: the dataset seed (keys the parked cars with ``cond["dynamic_seed"]``).
        conf: overrides of :data:`RENDER_DEFAULTS`.
    """

    def __init__(self, world: World, cond: dict[str, Any], camera: dict[str, Any], size: tuple[int, int],
                 seed: int = 0, conf: dict[str, Any] | None = None) -> None:
        pr = _pyrender()
        self.pr = pr
        self.world = world
        self.cond = cond
        self.camera = camera
        self.size = (int(size[0]), int(size[1]))
        if isinstance(conf, Frozen):  # a plan's render config: merged and checked already (scenes.plan)
            self.conf = conf
        else:
            self.conf = {**RENDER_DEFAULTS, **(conf or {})}
            check_config(self.conf)
        cloud = float(cond["cloud"])
        ambient = np.asarray(cond["ambient"], float) * (1 + 0.6 * cloud)
        self.scene = _ordered_scene_class()(bg_color=[0, 0, 0, 0], ambient_light=ambient)
        lit = pr.MetallicRoughnessMaterial(baseColorFactor=_WHITE, metallicFactor=0.0, roughnessFactor=0.9)
        e = float(self.conf["emissive"])
        glow = pr.MetallicRoughnessMaterial(baseColorFactor=_WHITE, metallicFactor=0.0, roughnessFactor=0.9,
                                            emissiveFactor=np.full(3, e, dtype=np.float64))
        cars = world.cars(cond, seed)
        self.near_nodes = []
        for chunk, car in zip(world.chunks, cars):
            parts = dict(chunk.parts)
            parts.update(car.parts)  # cars join the chunk's primitives: no extra draw calls
            painted = paint(parts, cond)
            prims = []
            if "lit" in painted:
                prims.append(_primitive(pr, *painted["lit"], lit, chunk.origin))
            if "emissive" in painted:
                prims.append(_primitive(pr, *painted["emissive"], glow, chunk.origin))
            node = None
            if prims:
                node = self.scene.add(pr.Mesh(prims, is_visible=False), name=f"a-near{chunk.index:05d}")
            self.near_nodes.append(node)
        self.far_nodes = []
        for chunk in world.far_chunks:
            painted = paint(chunk.parts, cond)
            node = None
            if "lit" in painted:
                node = self.scene.add(pr.Mesh([_primitive(pr, *painted["lit"], lit, chunk.origin)], is_visible=False),
                                      name=f"b-far{chunk.index:05d}")
            self.far_nodes.append(node)
        self._add_ground(pr)
        self._add_lights(pr, cloud)
        w, h = self.size
        self.cam = pr.PerspectiveCamera(yfov=camera_mod.yfov(camera, self.size), aspectRatio=w / h,
                                        znear=float(camera["znear"]), zfar=float(camera["zfar"]))
        self.cam_node = self.scene.add(self.cam, pose=np.eye(4), name="camera")
        self._sky = None
        self._visible: set[int] = set()
        self._far_visible: set[int] = set()

    # -- construction ---------------------------------------------------------
    def _add_ground(self, pr) -> None:
        x0, y0, x1, y1 = self.world.ground_bounds
        tris = np.array([[[x0, y0, 0], [x1, y0, 0], [x1, y1, 0]], [[x0, y0, 0], [x1, y1, 0], [x0, y1, 0]]], np.float32)
        uv = np.array([[0, 0], [1, 0], [1, 1], [0, 0], [1, 1], [0, 1]], np.float32)
        # the texture's row 0 is y0: flip v because GL samples v = 0 at the image's last row
        uv[:, 1] = 1 - uv[:, 1]
        rgba = np.ones((6, 4), np.float32)
        rgba[:, :3] = _rgb(self.cond["grass_color"]) ** 2.2  # sRGB -> linear, as paint() does
        tex = pr.Texture(source=self.world.ground_texture, source_channels="RGB")
        mat = pr.MetallicRoughnessMaterial(baseColorFactor=_WHITE, metallicFactor=0.0, roughnessFactor=1.0,
                                           baseColorTexture=tex)
        prim = pr.Primitive(positions=tris.reshape(-1, 3), normals=np.tile([0, 0, 1.0], (6, 1)).astype(np.float32),
                            texcoord_0=uv, color_0=rgba, material=mat)
        self.scene.add(pr.Mesh([prim]), name="c-ground")

    def _add_lights(self, pr, cloud: float) -> None:
        c = self.cond
        el, az = np.radians(c["sun_elevation_deg"]), np.radians(c["sun_azimuth_deg"])
        to_sun = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        sun_i = float(c["sun_intensity"]) * (1 - 0.75 * cloud)
        self.scene.add(pr.DirectionalLight(color=c["sun_color"], intensity=sun_i), pose=_pointing(to_sun), name="light0-sun")
        if float(c["sun_intensity"]) > 0.5:
            # skylight from the opposite side keeps faces turned from the sun from going flat
            # (not at night: every light costs every pixel, and moonlight needs no fill)
            fill = np.array([-to_sun[0], -to_sun[1], 1.5])
            self.scene.add(pr.DirectionalLight(color=_rgb(c["sky_top"]) ** 2.2 / max(1e-3, float(np.max(_rgb(c["sky_top"]) ** 2.2))),
                                               intensity=0.3 * sun_i + 0.25 * cloud * float(c["sun_intensity"])),
                           pose=_pointing(fill / np.linalg.norm(fill)), name="light1-fill")
        self.spots: list[Any] = []
        self.points: list[Any] = []
        self.headlight = None
        if c["headlight"]:
            cone = np.radians(float(self.conf["headlight_cone_deg"]))
            light = pr.SpotLight(color=[1.0, 0.95, 0.85], intensity=float(self.conf["headlight_intensity"]),
                                 innerConeAngle=0.4 * cone, outerConeAngle=cone)
            self.headlight = self.scene.add(light, pose=np.eye(4), name="light2-head")
        if c["lamps_on"] and len(self.world.lamps):
            n_spot = min(int(self.conf["lamp_spots"]), MAX_LIGHTS - (1 if self.headlight is not None else 0))
            for i in range(n_spot):
                light = pr.SpotLight(color=[1.0, 0.85, 0.6], intensity=0.0, innerConeAngle=0.5, outerConeAngle=1.1)
                self.spots.append(self.scene.add(light, pose=np.eye(4), name=f"light3-spot{i}"))
            for i in range(int(self.conf["lamp_points"])):
                light = pr.PointLight(color=[1.0, 0.85, 0.6], intensity=0.0)
                self.points.append(self.scene.add(light, pose=np.eye(4), name=f"light4-point{i}"))

    # -- per frame --------------------------------------------------------------
    def _set_visibility(self, s: float) -> None:
        near = set(self.world.chunks_near(s))
        if near != self._visible:
            for i, node in enumerate(self.near_nodes):
                if node is not None:
                    node.mesh.is_visible = i in near
            self._visible = near
        far = set(self.world.far_chunks_near(s))
        if far != self._far_visible:
            for i, node in enumerate(self.far_nodes):
                if node is not None:
                    node.mesh.is_visible = i in far
            self._far_visible = far

    def _set_lamps(self, pose: np.ndarray) -> None:
        if not (self.spots or self.points):
            return
        lamps = self.world.lamps
        cam = pose[:3, 3]
        ahead = cam - 12.0 * pose[:3, 2]  # favour lamps ahead: they light what the camera sees
        d = np.linalg.norm(lamps - ahead, axis=1)
        order = np.argsort(d, kind="stable")
        k = 0
        for node in self.spots:
            if k < len(order):
                p = np.eye(4)  # a spot shines along its -z: straight down
                p[:3, 3] = lamps[order[k]]
                self.scene.set_pose(node, p)
                node.light.intensity = float(self.conf["lamp_spot_intensity"])
            else:
                node.light.intensity = 0.0
            k += 1
        for node in self.points:
            if k < len(order):
                p = np.eye(4)
                p[:3, 3] = lamps[order[k]]
                self.scene.set_pose(node, p)
                node.light.intensity = float(self.conf["lamp_point_intensity"])
            else:
                node.light.intensity = 0.0
            k += 1

    def _sky_image(self, pitch: float) -> np.ndarray:
        """``(H, W, 3)`` float 0-255 sky gradient for a camera pitch (cached per pitch)."""
        # keyed on the exact pitch: a rounded key served the gradient of whichever frame
        # filled the cache first, so a frame's sky depended on the frames rendered before
        # it in that process (<= 1 grey level between 1 and 2 workers, demo dusk 160-161)
        key = float(pitch)
        if self._sky is not None and self._sky[0] == key:
            return self._sky[1]
        w, h = self.size
        fy = 0.5 * h / np.tan(0.5 * self.cam.yfov)
        rows = np.arange(h) + 0.5
        elev = pitch + np.arctan((0.5 * h - rows) / fy)
        a = np.clip(elev / np.radians(self.conf["sky_gradient_deg"]), 0, 1) ** 0.7
        top = np.asarray(self.cond["sky_top"], np.float32)
        hor = np.asarray(self.cond["sky_horizon"], np.float32)
        sky = hor[None] * (1 - a[:, None]) + top[None] * a[:, None]
        # cloud greys the sky, as dark as the time of day's horizon is
        cloud = float(self.cond["cloud"])
        overcast = _rgb(self.cond["cloud_color"]) * min(1.0, float(np.mean(hor)) / 0.84)
        sky = sky * (1 - cloud) + overcast[None] * cloud
        # the weather's fog veils the sky too
        f = np.clip(float(self.cond["fog_density"]) / 0.02, 0, 1)
        sky = sky * (1 - f) + _rgb(fog_color(self.cond))[None] * f
        img = np.broadcast_to(255.0 * sky[:, None, :], (h, w, 3)).astype(np.float32)
        self._sky = (key, img)
        return img

    def render(self, s: float, xyz: np.ndarray, yaw: float, pitch: float, roll: float = 0.0,
               return_depth: bool = False):
        """Render the frame of a camera at arc length ``s`` and pose (xyz, yaw, pitch, roll).

        Returns ``(H, W, 3)`` uint8 RGB (and the ``(H, W)`` depth in metres, 0 for sky,
        when ``return_depth``).
        """
        pose = camera_mod.look_matrix(np.asarray(xyz, float), yaw, pitch, roll)
        self.scene.set_pose(self.cam_node, pose)
        self._set_visibility(float(s))
        if self.headlight is not None:
            hp = camera_mod.look_matrix(np.asarray(xyz, float) + [0, 0, -0.4], yaw, pitch - np.radians(6.0), 0.0)
            self.scene.set_pose(self.headlight, hp)
        self._set_lamps(pose)
        color, depth = offscreen(self.size, int(self.conf["msaa"])).render(self.scene)
        return self.compose(color, depth, pitch, return_depth)

    def compose(self, color: np.ndarray, depth: np.ndarray, pitch: float, return_depth: bool = False):
        """Sky where nothing was drawn, then fog by depth: ``c' = c (1 - f) + fog f``,
        ``f = 1 - exp(-density * depth)``; the sky already carries its share of fog."""
        sky = depth <= 0
        density = float(self.cond["fog_density"])
        fog = (255.0 * _rgb(fog_color(self.cond))).astype(np.float32)
        img = color.astype(np.float32)
        if density > 0:
            keep = np.exp(depth * np.float32(-density))
            img -= fog
            img *= keep[..., None]
            img += fog
        img[sky] = self._sky_image(pitch)[sky]
        out = np.clip(img + 0.5, 0, 255).astype(np.uint8)
        return (out, depth) if return_depth else out


def check_config(conf: dict[str, Any]) -> None:
    """Raise ValueError naming a bad render config key or value."""
    unknown = sorted(set(conf) - set(RENDER_DEFAULTS))
    if unknown:
        raise ValueError(f"unknown render config key(s) {unknown}; known: {sorted(RENDER_DEFAULTS)}")
    if int(conf["msaa"]) not in (0, 2, 4, 8):
        raise ValueError(f"render msaa must be 0, 2, 4 or 8 samples, got {conf['msaa']!r}")
    for key in ("lamp_spots", "lamp_points"):
        if not 0 <= int(conf[key]) <= MAX_LIGHTS:
            raise ValueError(f"render {key} must be in [0, {MAX_LIGHTS}] (pyrender's limit), got {conf[key]!r}")


def _pointing(direction: np.ndarray) -> np.ndarray:
    """A pose whose +z axis is ``direction`` (pyrender lights shine along -z)."""
    z = np.asarray(direction, float)
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z)
    if np.linalg.norm(x) < 1e-6:
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, y, z
    return m
