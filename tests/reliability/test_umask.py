"""Defect 4: every file and folder the project writes gets the umask's mode (0644 / 0755
under umask 022), not mkstemp's 0600 or mkdtemp's 0700."""
from __future__ import annotations

import os
import stat
from pathlib import Path

import numpy as np
import pytest

import placematch_io
from scenes.dataset import RunWriter, write_json_atomic
from scenes.generate import main as generate
from scenes.presets import get_preset
from placeenv.cli import main as cli_main


@pytest.fixture
def umask_022():
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def _modes(root: Path) -> dict[str, int]:
    return {str(p.relative_to(root)): stat.S_IMODE(p.stat().st_mode) for p in [root, *root.rglob("*")]}


def _assert_umask_modes(root: Path) -> None:
    modes = _modes(root)
    bad = {k: oct(v) for k, v in modes.items() if v != (0o755 if (root / k).is_dir() else 0o644)}
    assert not bad, bad


def test_writer_helpers_honour_the_umask(tmp_path, umask_022):
    f = placematch_io.write_text_atomic(tmp_path / "a.txt", "x")
    write_json_atomic(tmp_path / "b.json", {"a": 1})
    d = placematch_io.make_temp_dir(tmp_path, ".t-")
    assert stat.S_IMODE(f.stat().st_mode) == 0o644
    assert stat.S_IMODE((tmp_path / "b.json").stat().st_mode) == 0o644
    assert stat.S_IMODE(d.stat().st_mode) == 0o755
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    png = placematch_io.save_figure(plt.figure(), tmp_path / "fig.png")  # scenes.show / speed plots / aligner plots
    assert stat.S_IMODE(png.stat().st_mode) == 0o644
    os.umask(0o077)
    g = placematch_io.write_text_atomic(tmp_path / "c.txt", "x")
    assert stat.S_IMODE(g.stat().st_mode) == 0o600


def test_run_writer_folders_and_files(tmp_path, umask_022):
    with RunWriter(tmp_path, "r", {"k": 1}) as w:
        w.add_frame(np.zeros((8, 8, 3), np.uint8))
        w.set_poses(np.zeros((1, 8)))
    _assert_umask_modes(tmp_path / "r")


def test_generated_dataset_is_readable_by_all(tmp_path, umask_022):
    out = generate(get_preset("demo", {"size": [32, 24], "frames": 3}), tmp_path / "ds", workers=1, progress=False)
    _assert_umask_modes(out)


def test_align_output_set_is_readable_by_all(frames, tmp_path, umask_022):
    test, ref = frames
    out = tmp_path / "out"
    assert cli_main(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "2", "--out", str(out)]) == 0
    _assert_umask_modes(out)


def test_scenario_cache_entries_are_readable_by_all(tmp_path, umask_022, monkeypatch):
    from placeenv import scenario

    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(scenario, "_generate", lambda conf, out, progress: generate(
        {**conf, "size": [32, 24], "frames": 2}, out, workers=1, progress=False))
    ds = scenario.ensure_scenario("demo")
    _assert_umask_modes(ds)
    run = scenario.load_dataset(ds)["day"]
    scenario.run_descriptors(run, "hog")
    _assert_umask_modes(tmp_path / "cache" / "descriptors")
