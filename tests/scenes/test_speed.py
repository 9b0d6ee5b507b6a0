"""Speed profiles: constant, smooth and highway-env stop-and-go, with their ground-truth invariants."""
from __future__ import annotations

import json
import math
import random

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from scenes.speed import (
    SPEED_PRESETS,
    SpeedConfigError,
    SpeedProfile,
    default_config,
    make_profile,
    plot_profiles,
)

FPS = 10.0


def _arrays_equal(a: SpeedProfile, b: SpeedProfile) -> bool:
    return all(x.tobytes() == y.tobytes() for x, y in ((a.t, b.t), (a.s, b.s), (a.v, b.v)))


def _check_common(p: SpeedProfile, route_length: float, fps: float) -> None:
    assert p.t.shape == p.s.shape == p.v.shape
    np.testing.assert_array_equal(p.t, np.arange(len(p)) / fps)
    assert p.s[0] == 0.0
    assert np.all(np.diff(p.s) >= 0.0)
    assert np.all(p.s <= route_length)
    assert np.all(p.v >= 0.0)
    # Frames run until the end is reached and no further.
    assert p.s[-1] == route_length
    assert np.all(p.s[:-1] < route_length)


@pytest.fixture(scope="module")
def stop_and_go() -> SpeedProfile:
    return make_profile("car-stop-and-go", route_length=1500.0, fps=FPS, seed=7)


# --------------------------------------------------------------------------- constant


def test_constant_is_v_times_t_with_exact_frame_count() -> None:
    p = make_profile({"kind": "constant", "speed": 10.0}, route_length=100.0, fps=FPS, seed=0)
    assert len(p) == 101  # 1 m per frame, frames at s = 0, 1, ..., 100
    np.testing.assert_array_equal(p.s, 10.0 * p.t)
    np.testing.assert_array_equal(p.v, np.full(101, 10.0))
    assert p.stops() == []
    _check_common(p, 100.0, FPS)


def test_constant_last_frame_clamped_at_route_end() -> None:
    p = make_profile({"kind": "constant", "speed": 3.0}, route_length=100.0, fps=FPS, seed=0)
    assert len(p) == math.ceil(100.0 / (3.0 / FPS)) + 1
    np.testing.assert_allclose(p.s[:-1], 3.0 * p.t[:-1], rtol=0, atol=1e-12)
    assert 3.0 * p.t[-1] > 100.0 and p.s[-1] == 100.0
    _check_common(p, 100.0, FPS)


@settings(max_examples=40, deadline=None)
@given(speed=st.floats(0.5, 40.0), length=st.floats(5.0, 3000.0), fps=st.floats(1.0, 60.0))
def test_constant_frame_count_property(speed: float, length: float, fps: float) -> None:
    p = make_profile({"kind": "constant", "speed": speed}, route_length=length, fps=fps, seed=1)
    _check_common(p, length, fps)
    assert abs(len(p) - (length / (speed / fps) + 1)) <= 1.0 + 1e-6


def test_faster_run_has_fewer_frames() -> None:
    slow = make_profile({"kind": "constant", "speed": 5.0}, 500.0, FPS, 0)
    fast = make_profile({"kind": "constant", "speed": 10.0}, 500.0, FPS, 0)
    assert len(fast) == 501 and len(slow) == 1001


def test_max_frames_caps_the_count() -> None:
    p = make_profile("car-varying", route_length=2000.0, fps=FPS, seed=3, max_frames=50)
    assert len(p) == 50 and not p.reaches_end
    q = make_profile("car-varying", route_length=2000.0, fps=FPS, seed=3)
    # The cap cuts the same profile, it does not make another one.
    np.testing.assert_array_equal(p.s, q.s[:50])
    assert q.reaches_end


# --------------------------------------------------------------------------- smooth


@pytest.mark.parametrize("preset", ["car-varying", "walking"])
def test_smooth_bounded_varying_and_smooth(preset: str) -> None:
    conf = SPEED_PRESETS[preset]
    lo, hi = conf["min_speed"], conf["max_speed"]
    p = make_profile(preset, route_length=1000.0, fps=FPS, seed=11)
    _check_common(p, 1000.0, FPS)
    assert p.v.min() >= lo and p.v.max() <= hi
    assert p.v.max() - p.v.min() > 0.3 * (hi - lo)  # really varies
    # Smooth: acceleration bounded by the fastest sinusoid, (hi - lo) / 2 * 2 pi / period.
    accel = np.abs(np.diff(p.v)) * FPS
    assert accel.max() <= (hi - lo) / 2 * 2 * np.pi / conf["period_range"][0] * 1.01
    # s is the integral of v: each frame step is the mean speed over it times 1/fps.
    # Trapezoid error bound over one frame, h^3 / 12 * max|v''|, doubled for slack.
    ds = np.diff(p.s)[:-1]  # the last step is clamped at the route end
    trapezoid = 0.5 * (p.v[:-2] + p.v[1:-1]) / FPS
    curvature = (hi - lo) / 2 * (2 * np.pi / conf["period_range"][0]) ** 2
    np.testing.assert_allclose(ds, trapezoid, rtol=0, atol=curvature / FPS ** 3 / 6 + 1e-12)
    assert p.stops() == []


def test_walking_is_about_1_4_m_per_s() -> None:
    p = make_profile("walking", route_length=300.0, fps=FPS, seed=2)
    assert 1.3 < p.s[-1] / p.t[-1] < 1.5


# --------------------------------------------------------------------------- stop and go


def test_stop_and_go_invariants(stop_and_go: SpeedProfile) -> None:
    p = stop_and_go
    _check_common(p, 1500.0, FPS)
    assert p.v.max() <= p.conf["target_speed"] + 1e-6


def test_stop_and_go_stops_at_every_light_for_its_dwell(stop_and_go: SpeedProfile) -> None:
    p = stop_and_go
    lights = p.events["stops"]
    assert len(lights) == round(3.0 * 1.5)  # stops_per_km * km
    stops = p.stops()
    # Every light turns green only after the ego stood still before it, and nothing else
    # makes the ego stand, so stops and lights pair up in order.
    assert len(stops) == len(lights)
    for (first, last), light in zip(stops, lights):
        assert last > first
        assert (last - first) / FPS >= light["dwell"] - 2.0 / FPS
        assert np.all(p.s[first:last + 1] == p.s[first])
        assert np.all(p.v[first + 1:last] == 0.0)
        # Standing before the light (behind the IDM jam gap, maybe behind a queued lead).
        assert light["s"] - 60.0 < p.s[first] < light["s"]
        assert light["stood_at"] is not None and light["green_at"] is not None


def test_stop_and_go_slows_behind_a_lead() -> None:
    conf = {"kind": "stop_and_go", "stops_per_km": 0.0, "leads_per_km": 1.0,
            "lead_speed": [4.0, 4.0], "lead_follow_distance": [300.0, 300.0]}
    p = make_profile(conf, route_length=1000.0, fps=FPS, seed=5)
    free = make_profile({**conf, "leads_per_km": 0.0}, route_length=1000.0, fps=FPS, seed=5)
    _check_common(p, 1000.0, FPS)
    target = p.conf["target_speed"]
    # Without the lead the ego keeps its free-flow speed all the way.
    np.testing.assert_allclose(free.v, target, atol=1e-6)
    (lead,) = p.events["leads"]
    assert lead["entered_at"] is not None
    # Following: a stretch of at least 20 s at about the lead's speed, well below target.
    following = np.abs(p.v - 4.0) < 0.5
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate(([0], following, [0]))))).max()
    assert runs / FPS >= 20.0
    assert p.stops() == []  # following a moving lead never stops the ego
    # After the lead leaves the ego returns to free flow.
    assert p.v[-1] > 0.95 * target
    assert len(p) > len(free) + 20.0 * FPS


def test_stop_and_go_clamps_negative_idm_speed() -> None:
    # Starting from rest right behind a light's position with a short appear distance
    # makes IDM brake hard; highway-env's IDM would then roll backwards.
    conf = {"kind": "stop_and_go", "target_speed": 8.0, "stops_per_km": 10.0,
            "min_stop_gap": 30.0, "appear_distance": 17.0, "leads_per_km": 0.0,
            "initial_speed": 0.0}
    p = make_profile(conf, route_length=400.0, fps=30.0, seed=4)
    assert p.events["clamped_steps"] > 0  # IDM did ask for a negative speed
    _check_common(p, 400.0, 30.0)
    start, *stops = p.stops()
    assert start[0] == 0  # standing start from initial_speed 0
    assert len(stops) == len(p.events["stops"]) >= 3


# --------------------------------------------------------------------------- determinism


@pytest.mark.parametrize("preset", ["car-constant", "car-varying", "car-stop-and-go", "walking"])
def test_same_seed_same_bytes(preset: str) -> None:
    a = make_profile(preset, route_length=600.0, fps=FPS, seed=21)
    # highway-env and numpy must not read the global random state.
    np.random.seed(12345)
    random.seed(12345)
    b = make_profile(preset, route_length=600.0, fps=FPS, seed=21)
    assert _arrays_equal(a, b)
    assert a.to_dict() == b.to_dict()


@pytest.mark.parametrize("preset", ["car-varying", "car-stop-and-go"])
def test_different_seeds_desynchronise(preset: str) -> None:
    a = make_profile(preset, route_length=600.0, fps=FPS, seed=1)
    b = make_profile(preset, route_length=600.0, fps=FPS, seed=2)
    n = min(len(a), len(b))
    # Frame j of one run is not the same place in the other.
    assert np.abs(a.s[:n] - b.s[:n]).max() > 10.0


def test_shared_profile_synchronises_runs() -> None:
    # Runs that share conf and seed get the same s at every frame; another kind does not.
    runs = [make_profile("car-stop-and-go", 500.0, FPS, seed=9) for _ in range(2)]
    assert _arrays_equal(*runs)
    other = make_profile("car-constant", 500.0, FPS, seed=9)
    n = min(len(other), len(runs[0]))
    assert np.abs(other.s[:n] - runs[0].s[:n]).max() > 10.0


# --------------------------------------------------------------------------- records


def test_stops_finds_runs_of_equal_s() -> None:
    s = np.array([0.0, 1.0, 1.0, 1.0, 2.0, 3.0, 3.0])
    p = SpeedProfile(t=np.arange(7) / FPS, s=s, v=np.zeros(7), conf={}, seed=0, fps=FPS,
                     route_length=3.0)
    assert p.stops() == [(1, 3), (5, 6)]


def test_to_dict_is_json_and_records_config_and_seed(stop_and_go: SpeedProfile) -> None:
    d = json.loads(json.dumps(stop_and_go.to_dict()))
    assert d["seed"] == 7
    assert d["conf"] == {**default_config("stop_and_go"), **SPEED_PRESETS["car-stop-and-go"]}
    assert d["n_frames"] == len(stop_and_go)
    assert [tuple(x) for x in d["stops"]] == stop_and_go.stops()
    # Rebuilding from the record gives the same profile.
    again = make_profile(d["conf"], d["route_length"], d["fps"], d["seed"])
    assert _arrays_equal(again, stop_and_go)


def test_profile_arrays_are_read_only() -> None:
    p = make_profile("car-constant", 50.0, FPS, 0)
    with pytest.raises(ValueError):
        p.s[0] = 1.0


def test_plot_profiles_writes_a_png(tmp_path, stop_and_go: SpeedProfile) -> None:
    out = plot_profiles({"stop-and-go": stop_and_go,
                         "constant": make_profile("car-constant", 1500.0, FPS, 0)},
                        tmp_path / "speed.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in tmp_path.iterdir()] == ["speed.png"]  # no temp file left


def test_every_preset_is_valid() -> None:
    for name, conf in SPEED_PRESETS.items():
        assert make_profile(conf, 200.0, FPS, 0, max_frames=5).conf["kind"] == conf["kind"], name


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("conf, match", [
    ({"kind": "teleport"}, "teleport"),
    ({"speed": 3.0}, "kind"),
    ({"kind": "constant", "sped": 3.0}, "sped"),
    ({"kind": "constant", "speed": -1.0}, "speed"),
    ({"kind": "constant", "speed": 0.0}, "speed"),
    ({"kind": "constant", "speed": "fast"}, "speed"),
    ({"kind": "smooth", "min_speed": 5.0, "max_speed": 2.0}, "min_speed"),
    ({"kind": "smooth", "min_speed": -1.0}, "min_speed"),
    ({"kind": "smooth", "period_range": [30.0]}, "period_range"),
    ({"kind": "smooth", "n_components": 0}, "n_components"),
    ({"kind": "stop_and_go", "target_speed": -5.0}, "target_speed"),
    ({"kind": "stop_and_go", "stop_dwell": [10.0, 2.0]}, "stop_dwell"),
    ({"kind": "stop_and_go", "appear_distance": 5.0}, "appear_distance"),
    ({"kind": "stop_and_go", "lead_speed": [0.0, 3.0]}, "lead_speed"),
    ({"kind": "stop_and_go", "dt": 0.5}, "dt"),
    ("no-such-preset", "no-such-preset"),
])
def test_bad_conf_names_the_input(conf, match: str) -> None:
    with pytest.raises(SpeedConfigError, match=match):
        make_profile(conf, 100.0, FPS, 0)


@pytest.mark.parametrize("kwargs, match", [
    ({"route_length": 0.0}, "route_length"),
    ({"route_length": -10.0}, "route_length"),
    ({"fps": 0.0}, "fps"),
    ({"fps": float("nan")}, "fps"),
    ({"seed": -1}, "seed"),
    ({"max_frames": 0}, "max_frames"),
])
def test_bad_arguments_name_the_input(kwargs: dict, match: str) -> None:
    args = {"conf": "car-stop-and-go", "route_length": 100.0, "fps": FPS, "seed": 0, **kwargs}
    with pytest.raises(SpeedConfigError, match=match):
        make_profile(**args)


def test_unknown_kind_in_default_config() -> None:
    with pytest.raises(ValueError, match="warp"):
        default_config("warp")
