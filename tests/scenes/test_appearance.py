"""Conditions change appearance measurably: night, snow, fog (rendered at identical poses)."""
from __future__ import annotations

import numpy as np
import pytest

from scenes.camera import camera_poses, resolve_camera, yfov
from scenes.conditions import resolve_condition
from scenes.render import SceneRenderer
from scenes.route import Route
from scenes.world import World

SIZE = (160, 120)
SEED = 4


@pytest.fixture(scope="module")
def scene():
    route = Route({"length": 300.0}, seed=SEED)
    world = World(route, {}, seed=SEED)
    cam = resolve_camera({"height": 1.5, "lateral_offset": 1.6, "jitter_seed": 1})
    s = np.linspace(20, 280, 8)
    return world, cam, s, camera_poses(route, s, cam, SEED)


def _render(scene, condition) -> tuple[np.ndarray, np.ndarray]:
    world, cam, s, p = scene
    r = SceneRenderer(world, resolve_condition(condition), cam, SIZE, seed=SEED)
    out = [r.render(s[j], p["xyz"][j], p["yaw"][j], p["pitch"][j], p["roll"][j], return_depth=True) for j in range(len(s))]
    return np.stack([o[0] for o in out]), np.stack([o[1] for o in out])


def _luma(rgb: np.ndarray) -> np.ndarray:
    return rgb.astype(float) @ np.array([0.299, 0.587, 0.114])


def _world_z(scene, depth: np.ndarray) -> np.ndarray:
    """Height above the ground of every pixel's surface point (from the depth buffer)."""
    world, cam, s, p = scene
    w, h = SIZE
    f = 0.5 * h / np.tan(0.5 * yfov(cam, SIZE))
    u, v = np.meshgrid(np.arange(w) + 0.5 - w / 2, h / 2 - (np.arange(h) + 0.5))
    from scenes.camera import look_matrix

    z = np.empty_like(depth)
    for j in range(len(s)):
        pose = look_matrix(p["xyz"][j], p["yaw"][j], p["pitch"][j], p["roll"][j])
        d = depth[j]
        cam_pts = np.stack([u * d / f, v * d / f, -d], axis=-1)  # pyrender depth is view-space z
        z[j] = cam_pts @ pose[:3, :3].T[:, 2] + pose[2, 3]
    return z


def test_night_is_much_darker_than_day(scene) -> None:
    day, _ = _render(scene, "day")
    night, _ = _render(scene, "night")
    assert _luma(night).mean() < 0.35 * _luma(day).mean()
    # but not black: lamps, lit windows and the headlight leave something to match
    assert (_luma(night) > 120).mean() > 0.003


def test_winter_ground_is_brighter_than_summer(scene) -> None:
    summer, depth = _render(scene, "summer")
    winter, depth_w = _render(scene, "winter")
    # pixels showing the ground plane (not road or kerb) in both; bare trees uncover more in winter
    ground = (depth > 0) & (np.abs(_world_z(scene, depth)) < 0.02)
    ground &= (depth_w > 0) & (np.abs(_world_z(scene, depth_w)) < 0.02)
    assert ground.sum() > 1000  # a suburb: most of the view is road, kerb, walls and trees
    ls, lw = _luma(summer)[ground].mean(), _luma(winter)[ground].mean()
    assert lw > ls + 60, (ls, lw)


def test_fog_lowers_contrast_with_distance(scene) -> None:
    clear, depth = _render(scene, "day")
    fog, _ = _render(scene, "fog")
    lc, lf = _luma(clear), _luma(fog)
    near = (depth > 0) & (depth < 15)
    far = depth > 60
    assert near.mean() > 0.05 and far.mean() > 0.02

    def contrast(l, mask):
        return l[mask].std()

    keep_near = contrast(lf, near) / contrast(lc, near)
    keep_far = contrast(lf, far) / contrast(lc, far)
    assert keep_far < 0.5 and keep_far < 0.8 * keep_near, (keep_near, keep_far)
    # far surfaces take the fog's colour
    fog_luma = 255 * np.array(resolve_condition("fog")["fog_color"]) @ np.array([0.299, 0.587, 0.114])
    assert abs(lf[far].mean() - fog_luma) < abs(lc[far].mean() - fog_luma)
