"""The camera of a run: height, field of view, lateral offset and a small seeded jitter.

The camera rides along the route at the run's arc lengths ``s``. Its ground position is
the route centre moved ``lateral_offset`` metres to the left (negative: right), like
Gardens Point's day_left and day_right walks; it looks along the route's tangent, pitched
by ``pitch_deg``. Jitter is a smooth random wobble (yaw, pitch, roll, lateral, height)
from ``jitter_seed``: white noise low-pass filtered over ``jitter_smooth`` frames and
rescaled to the configured standard deviations, so the same seed and frame count give
the same wobble.
"""
from __future__ import annotations

from typing import Any

import numpy as np
from scipy.ndimage import gaussian_filter1d

from .route import Route

CAMERA_DEFAULTS: dict[str, Any] = {
    "height": 1.6,  # metres above the ground
    "fov_deg": 70.0,  # horizontal field of view
    "pitch_deg": -2.0,  # negative looks down
    "lateral_offset": 0.0,  # metres left of the road centre (negative: right)
    "yaw_deg": 0.0,  # constant heading offset from the direction of travel
    "jitter_seed": 0,
    "jitter_yaw_deg": 0.8,  # standard deviations of the wobble
    "jitter_pitch_deg": 0.4,
    "jitter_roll_deg": 0.3,
    "jitter_lateral": 0.08,
    "jitter_height": 0.03,
    "jitter_smooth": 6.0,  # frames: the wobble's correlation length
    "znear": 0.3,
    "zfar": 1500.0,
}


class CameraError(ValueError):
    """A camera config that cannot be used; the message names the field."""


def default_config() -> dict[str, Any]:
    """The camera config every preset starts from."""
    return dict(CAMERA_DEFAULTS)


def resolve_camera(conf: dict[str, Any] | None) -> dict[str, Any]:
    """Merge ``conf`` over :data:`CAMERA_DEFAULTS` and check it.

    Raises:
        CameraError: an unknown key or an out-of-range value, named.
    """
    conf = dict(conf or {})
    unknown = sorted(set(conf) - set(CAMERA_DEFAULTS))
    if unknown:
        raise CameraError(f"unknown camera key(s) {unknown}; known: {sorted(CAMERA_DEFAULTS)}")
    c = {**CAMERA_DEFAULTS, **conf}
    if not 0 < float(c["fov_deg"]) < 170:
        raise CameraError(f"camera fov_deg must be in (0, 170), got {c['fov_deg']!r}")
    if not float(c["height"]) > 0:
        raise CameraError(f"camera height must be > 0, got {c['height']!r}")
    if not 0 < float(c["znear"]) < float(c["zfar"]):
        raise CameraError(f"camera needs 0 < znear < zfar, got {c['znear']!r}, {c['zfar']!r}")
    for k in ("jitter_yaw_deg", "jitter_pitch_deg", "jitter_roll_deg", "jitter_lateral", "jitter_height", "jitter_smooth"):
        if not float(c[k]) >= 0:
            raise CameraError(f"camera {k} must be >= 0, got {c[k]!r}")
    c["jitter_seed"] = int(c["jitter_seed"])
    return c


def yfov(conf: dict[str, Any], size: tuple[int, int]) -> float:
    """Vertical field of view (radians) for a horizontal ``fov_deg`` at ``size = (W, H)``."""
    w, h = size
    return float(2 * np.arctan(np.tan(np.radians(conf["fov_deg"]) / 2) * h / w))


def jitter(conf: dict[str, Any], n: int, seed: int) -> np.ndarray:
    """``(n, 5)`` smooth wobble: yaw, pitch, roll (radians), lateral, height (m).

    ``seed`` is the dataset seed; the wobble stream is keyed by it and ``jitter_seed``.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xCA3E7A, int(conf["jitter_seed"])]))
    noise = rng.standard_normal((max(n, 1), 5))
    sigma = float(conf["jitter_smooth"])
    if sigma > 0 and n > 1:
        noise = gaussian_filter1d(noise, sigma, axis=0, mode="reflect")
        std = noise.std(axis=0)
        noise = noise / np.where(std > 0, std, 1.0)
    scale = np.array([
        np.radians(conf["jitter_yaw_deg"]), np.radians(conf["jitter_pitch_deg"]), np.radians(conf["jitter_roll_deg"]),
        conf["jitter_lateral"], conf["jitter_height"],
    ], dtype=float)
    return noise[:n] * scale


def camera_poses(route: Route, s: np.ndarray, conf: dict[str, Any], seed: int) -> dict[str, np.ndarray]:
    """Camera pose at each arc length ``s``: positions, angles and the recorded offset.

    Returns a dict of arrays: ``xyz`` (n, 3), ``yaw``, ``pitch``, ``roll`` (n,) radians,
    ``lateral`` (n,) metres left of the centre (offset plus wobble). The camera sits on
    the route: ``xyz[:, :2] == route.offset_position(s, lateral)``.
    """
    s = np.asarray(s, dtype=float)
    j = jitter(conf, len(s), seed)
    lateral = float(conf["lateral_offset"]) + j[:, 3]
    xy = route.offset_position(s, lateral)
    z = float(conf["height"]) + j[:, 4]
    return {
        "xyz": np.column_stack([xy, z]),
        "yaw": route.yaw(s) + np.radians(float(conf["yaw_deg"])) + j[:, 0],
        "pitch": np.radians(float(conf["pitch_deg"])) + j[:, 1],
        "roll": j[:, 2],
        "lateral": lateral,
    }


def look_matrix(xyz: np.ndarray, yaw: float, pitch: float, roll: float) -> np.ndarray:
    """4x4 camera-to-world pose in pyrender's convention (looks along -Z, +Y up), z up world."""
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    forward = np.array([cy * cp, sy * cp, sp])
    right = np.array([sy, -cy, 0.0])
    up = np.cross(right, forward)
    cr, sr = np.cos(roll), np.sin(roll)
    right, up = cr * right + sr * up, -sr * right + cr * up
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, -forward, xyz
    return m
