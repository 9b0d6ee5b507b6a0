"""Generation: layout on disk, determinism, resume, atomicity, config mismatch."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import pytest

import scenes.generate as gen
from scenes.dataset import POSE_FIELDS, DatasetError, load_dataset
from scenes.generate import GenerateError
from scenes.presets import get_preset

ROOT = Path(__file__).resolve().parents[2]


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_layout_matches_the_design(demo_dataset: Path, demo_conf: dict) -> None:
    meta = json.loads((demo_dataset / "dataset.json").read_text())
    assert meta["seed"] == demo_conf["seed"] and meta["runs"] == ["day", "dusk", "winter", "night"]
    assert meta["test"] == "night" and meta["synchronised"] is False
    assert meta["config"]["name"] == "demo" and meta["config"]["size"] == [96, 72]
    assert {"numpy", "pyrender", "trimesh", "highway-env", "placematch"} <= set(meta["versions"])
    for name in meta["runs"]:
        run_dir = demo_dataset / name
        header = (run_dir / "poses.csv").read_text().splitlines()[0]
        assert header == ",".join(POSE_FIELDS)
        run = json.loads((run_dir / "run.json").read_text())
        assert {"condition", "speed", "camera"} <= set(run) and run["complete"]
        assert run["condition"]["name"] and run["speed"]["conf"]["kind"] in ("constant", "smooth")
        frames = sorted((run_dir / "frames").iterdir())
        assert len(frames) == run["num_frames"] and frames[0].name == "000000.png"
        assert cv2.imread(str(frames[0])).shape == (72, 96, 3)
    assert not list(demo_dataset.glob(".*"))  # no temporary leftovers
    ds = load_dataset(demo_dataset)
    assert ds.references == ["day", "dusk", "winter"]
    assert ds["day"].images().shape == (len(ds["day"]), 72, 96, 3)


def test_same_config_is_byte_identical_with_two_workers(demo_dataset: Path, demo_conf: dict, tmp_path: Path) -> None:
    again = gen.main(demo_conf, tmp_path / "again", workers=2, progress=False)
    a, b = _files(demo_dataset), _files(again)
    assert a.keys() == b.keys()
    different = [k for k in a if a[k] != b[k]]
    assert not different, f"{len(different)} files differ, e.g. {different[:3]}"
    assert sum(k.endswith(".png") for k in a) > 400


def test_rerun_of_a_finished_dataset_does_nothing(demo_dataset: Path, demo_conf: dict) -> None:
    before = {p: p.stat().st_mtime_ns for p in demo_dataset.rglob("*")}
    gen.main(demo_conf, demo_dataset, workers=1, progress=False)
    assert {p: p.stat().st_mtime_ns for p in demo_dataset.rglob("*")} == before


def test_a_different_config_is_refused_naming_the_run(demo_dataset: Path, demo_conf: dict) -> None:
    before = _files(demo_dataset)
    other = {**demo_conf, "seed": demo_conf["seed"] + 1}
    with pytest.raises(GenerateError, match=r"run 'day'.*seed"):
        gen.main(other, demo_dataset, workers=1, progress=False)
    with pytest.raises(GenerateError, match=r"run 'day'.*camera"):
        gen.main(get_preset("demo", {"size": [96, 72], "runs": {"day": {"camera": {"fov_deg": 60.0}}}}),
                 demo_dataset, workers=1, progress=False)
    assert _files(demo_dataset) == before


def _tiny(frames: int = 6) -> dict:
    return get_preset("demo", {"size": [48, 36], "frames": frames})


def test_failure_mid_generation_leaves_no_half_run_and_resumes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    out = tmp_path / "ds"
    real = gen.render_block

    def flaky(task):
        if task["run"] == "winter":
            raise RuntimeError("injected renderer failure")
        return real(task)

    monkeypatch.setattr(gen, "render_block", flaky)
    with pytest.raises(RuntimeError, match="injected"):
        gen.main(_tiny(), out, workers=1, progress=False)
    assert sorted(p.name for p in out.iterdir()) == ["day", "dusk"]  # no partial folder, no dataset.json
    with pytest.raises(DatasetError, match="dataset.json"):
        load_dataset(out)
    done = {p: p.stat().st_mtime_ns for p in (out / "day").rglob("*")}

    rendered: list[str] = []
    monkeypatch.setattr(gen, "render_block", lambda task: (rendered.append(task["run"]), real(task))[1])
    gen.main(_tiny(), out, workers=1, progress=False)
    assert set(rendered) == {"winter", "night"}  # finished runs were not redone
    assert {p: p.stat().st_mtime_ns for p in (out / "day").rglob("*")} == done
    assert len(load_dataset(out).runs) == 4


def test_killed_generation_resumes_to_the_same_bytes(tmp_path: Path, demo_dataset: Path) -> None:
    out = tmp_path / "ds"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "placeenv.cli", "generate", "demo", "--out", str(out), "--size", "96x72",
           "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 120
        while not (out / "day" / "run.json").is_file():
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.time() < deadline, "the first run never finished"
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not (out / "dataset.json").exists()
    with pytest.raises(DatasetError):
        load_dataset(out)
    # whatever was in flight is hidden in a temporary folder the loader never lists
    visible = sorted(p.name for p in out.iterdir() if not p.name.startswith("."))
    assert visible and all((out / name / "run.json").is_file() for name in visible) and "night" not in visible
    kept = {name: (out / name / "run.json").stat().st_mtime_ns for name in visible}

    gen.main(get_preset("demo", {"size": [96, 72]}), out, workers=1, progress=False)
    assert {name: (out / name / "run.json").stat().st_mtime_ns for name in visible} == kept
    assert not list(out.glob(".*"))
    a, b = _files(demo_dataset), _files(out)
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a)


def test_bad_config_fails_before_any_output(tmp_path: Path) -> None:
    cases = [
        ({"size": [8, 8]}, "size"),
        ({"frames": 0}, "frames"),
        ({"fps": -1.0}, "fps"),
        ({"test": "tuesday"}, "tuesday"),
        ({"runs": {"day": {"condition": "midnight"}}}, "midnight"),
        ({"runs": {"night": {"speed": {"kind": "warp"}}}}, "warp"),
        ({"synchronised": True}, "synchronised"),  # the demo's night run has its own speed
    ]
    for over, word in cases:
        out = tmp_path / f"out-{word}"
        with pytest.raises(ValueError, match=word):
            gen.main(get_preset("demo", over), out, workers=1, progress=False)
        assert not out.exists()
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    with pytest.raises(GenerateError, match="not a folder|not writable"):
        gen.main(get_preset("demo"), blocker, workers=1, progress=False)
    with pytest.raises(GenerateError, match="not writable"):
        gen.main(get_preset("demo"), blocker / "sub", workers=1, progress=False)
