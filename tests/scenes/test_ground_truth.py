"""Exact ground truth: synchronised and desynchronised runs, stops, poses on the route."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from scenes.dataset import load_dataset
from scenes.route import Route


def _route(ds) -> Route:
    return Route(ds.meta["config"]["route"], seed=ds.meta["seed"])


def test_synchronised_runs_share_s_frame_by_frame(twin_dataset: Path) -> None:
    ds = load_dataset(twin_dataset)
    assert ds.meta["synchronised"]
    s = [ds[name].s for name in ds.meta["runs"]]
    assert all(np.array_equal(s[0], other) for other in s[1:])
    assert all(np.array_equal(ds["a"].column("t"), ds[n].column("t")) for n in ds.meta["runs"])


def test_desynchronised_runs_differ_in_s_of_t(demo_dataset: Path, iiith_dataset: Path) -> None:
    demo = load_dataset(demo_dataset)
    day, night = demo["day"], demo["night"]
    n = min(len(day), len(night))
    assert np.abs(day.s[:n] - night.s[:n]).max() > 3.0  # well over a frame's spacing apart
    iiith = load_dataset(iiith_dataset)
    a, b = (iiith[r] for r in iiith.meta["runs"])
    n = min(len(a), len(b))
    assert np.abs(a.s[:n] - b.s[:n]).max() > 3.0
    for ds in (demo, iiith):
        for run in ds.runs.values():
            assert np.all(np.diff(run.s) >= 0) and run.s[0] == 0.0
            assert np.isclose(run.s[-1], ds.meta["config"]["route"]["length"])


def test_stop_and_go_runs_contain_stops(iiith_dataset: Path) -> None:
    ds = load_dataset(iiith_dataset)
    for run in ds.runs.values():
        still = np.diff(run.s) == 0
        # a stop: s constant over several consecutive frames (at 5 fps, >= 1 s)
        longest = max((len(x) for x in "".join("1" if v else "0" for v in still).split("0")), default=0)
        assert longest >= 5, f"run {run.name}: no stop in its s(t)"
        assert run.meta["speed"]["stops"], f"run {run.name}: the profile records no stops"


def test_poses_lie_on_the_route_at_the_recorded_s(demo_dataset: Path) -> None:
    ds = load_dataset(demo_dataset)
    route = _route(ds)
    for run in ds.runs.values():
        lat = run.column("lateral_offset")
        xy = route.offset_position(run.s, lat)
        assert np.abs(run.xy - xy).max() < 1e-5  # the CSV's 6 decimals
        assert np.abs(lat - run.meta["camera"]["lateral_offset"]).max() < 0.5
        # the recorded heading follows the route up to the camera's small yaw wobble
        d = np.angle(np.exp(1j * (run.column("yaw") - route.yaw(run.s))))
        assert np.abs(d).max() < np.radians(4.0)
        z = run.column("z")
        assert np.abs(z - run.meta["camera"]["height"]).max() < 0.2


def test_same_condition_and_camera_render_identical_frames(twin_dataset: Path) -> None:
    ds = load_dataset(twin_dataset)
    a, b, c = ds["a"], ds["b"], ds["c"]
    assert np.array_equal(a.poses, b.poses)
    for pa, pb in zip(a.frame_paths(), b.frame_paths()):
        assert pa.read_bytes() == pb.read_bytes()
    # the control: another jitter seed moves the camera, so the frames differ
    assert not np.array_equal(a.poses, c.poses)
    assert sum(pa.read_bytes() != pc.read_bytes() for pa, pc in zip(a.frame_paths(), c.frame_paths())) > len(a) // 2
    run = json.loads((twin_dataset / "a" / "run.json").read_text())
    assert run["condition"] == json.loads((twin_dataset / "b" / "run.json").read_text())["condition"]
