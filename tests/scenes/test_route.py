"""The route: arc-length parameterisation, smoothness, seeding; the camera wobble."""
from __future__ import annotations

import numpy as np
import pytest

from scenes.camera import CameraError, camera_poses, jitter, resolve_camera
from scenes.route import Route, RouteError


def test_position_is_parameterised_by_arc_length() -> None:
    route = Route({"length": 900.0}, seed=3)
    s = np.linspace(0, 900, 3001)
    p = route.position(s)
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    # chord of a 0.3 m step on a curve of radius >= 100 m equals the arc to well under 1 mm
    assert np.allclose(step, np.diff(s), atol=2e-3)
    assert np.allclose(np.linalg.norm(route.tangent(s), axis=1), 1.0)
    assert np.allclose(route.position(0.0), route.position(np.array([0.0]))[0])


def test_route_is_smooth_open_and_bounded_in_heading() -> None:
    route = Route({"length": 2000.0, "max_heading_deg": 60.0}, seed=11)
    lo, hi = route.extent
    s = np.linspace(lo, hi, 5000)
    yaw = route.yaw(s)
    assert np.all(np.abs(yaw) <= np.radians(60.0) + 0.05)  # never turns back: no loops
    assert np.max(np.abs(route.curvature(s))) < 1 / 50.0  # no kinks: radius above 50 m
    p = route.position(s)
    assert np.all(np.diff(p[:, 0]) > 0)  # x grows monotonically: the curve never crosses itself
    assert np.linalg.norm(p[-1] - p[0]) > 0.5 * (hi - lo)


def test_same_seed_same_route_other_seed_other_route() -> None:
    a, b, c = Route({}, seed=5), Route({}, seed=5), Route({}, seed=6)
    s = np.linspace(0, 800, 50)
    assert np.array_equal(a.position(s), b.position(s))
    assert np.abs(a.position(s) - c.position(s)).max() > 5.0


def test_offset_position_is_left_of_travel() -> None:
    route = Route({}, seed=1)
    s = np.array([100.0, 400.0])
    left = route.offset_position(s, np.array([2.0, 2.0])) - route.position(s)
    t = route.tangent(s)
    cross = t[:, 0] * left[:, 1] - t[:, 1] * left[:, 0]
    assert np.allclose(cross, 2.0) and np.allclose((t * left).sum(1), 0.0)


@pytest.mark.parametrize("conf, word", [({"length": -5.0}, "length"), ({"lenght": 5.0}, "lenght"),
                                        ({"max_turn_deg": 120.0}, "max_turn_deg")])
def test_bad_route_config_is_named(conf: dict, word: str) -> None:
    with pytest.raises(RouteError, match=word):
        Route(conf, seed=0)


def test_jitter_is_seeded_smooth_and_scaled() -> None:
    conf = resolve_camera({"jitter_seed": 3, "jitter_yaw_deg": 1.0})
    a, b = jitter(conf, 400, seed=0), jitter(conf, 400, seed=0)
    other = jitter(resolve_camera({"jitter_seed": 4, "jitter_yaw_deg": 1.0}), 400, seed=0)
    assert np.array_equal(a, b) and not np.allclose(a, other)
    assert np.isclose(a[:, 0].std(), np.radians(1.0), rtol=1e-6)
    # smooth: consecutive frames differ much less than the wobble's spread
    assert np.abs(np.diff(a[:, 0])).mean() < 0.3 * a[:, 0].std()


def test_camera_sits_on_route_at_its_offset() -> None:
    route = Route({}, seed=2)
    cam = resolve_camera({"lateral_offset": -1.5, "height": 2.0})
    s = np.linspace(0, 700, 120)
    p = camera_poses(route, s, cam, seed=9)
    assert np.allclose(p["xyz"][:, :2], route.offset_position(s, p["lateral"]))
    assert abs(p["lateral"].mean() + 1.5) < 0.05 and abs(p["xyz"][:, 2].mean() - 2.0) < 0.02


def test_bad_camera_is_named() -> None:
    with pytest.raises(CameraError, match="fov_deg"):
        resolve_camera({"fov_deg": 0})
    with pytest.raises(CameraError, match="heigth"):
        resolve_camera({"heigth": 1.0})
