"""Scenario resolution and the on-disk caches (scenarios and descriptors)."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

import placeenv  # noqa: F401
from placeenv import scenario
from synthetic import make_dataset


@pytest.fixture
def fake_presets(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> list[dict[str, Any]]:
    """A stand-in generator: writes a small synthetic dataset and records every call."""
    calls: list[dict[str, Any]] = []

    def config(preset: str, seed: int = 0, size: Any = None) -> dict[str, Any]:
        if preset != "tiny":
            raise scenario.ScenarioError(f"unknown scenario {preset!r}; presets: ['tiny']")
        return {"preset": preset, "seed": seed, "size": list(scenario._normalise_size(size) or (64, 48))}

    def generate(conf: dict[str, Any], out_dir: Path, progress: bool) -> Path:
        calls.append({"conf": conf, "out_dir": Path(out_dir)})
        assert Path(out_dir).name.endswith(".partial")  # rendered aside, renamed when complete
        return make_dataset(Path(out_dir), size=tuple(conf["size"]), seed=conf["seed"])

    monkeypatch.setattr(scenario, "scenario_config", config)
    monkeypatch.setattr(scenario, "_generate", generate)
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "cache"))
    return calls


def test_scenario_generated_once_and_cached(fake_presets: list, tmp_path: Path) -> None:
    e1 = gym.make("PlaceMatch-v0", scenario="tiny", scenario_seed=3, obs_type="descriptor")
    assert len(fake_presets) == 1
    root = e1.unwrapped.dataset.root
    assert root.parent == tmp_path / "cache" / "scenarios"
    assert root.name.startswith("tiny-seed3-64x48-")
    assert not list(root.parent.glob("*.partial"))
    e2 = gym.make("PlaceMatch-v0", scenario="tiny", scenario_seed=3, obs_type="image")
    assert len(fake_presets) == 1  # the second make rendered nothing
    assert e2.unwrapped.dataset.root == root
    # another seed or size is another entry
    gym.make("PlaceMatch-v0", scenario="tiny", scenario_seed=4, obs_type="descriptor")
    gym.make("PlaceMatch-v0", scenario="tiny", scenario_seed=3, size="32x24", obs_type="descriptor")
    assert len(fake_presets) == 3
    assert len([p for p in (tmp_path / "cache" / "scenarios").iterdir() if p.is_dir()]) == 3


def test_unknown_scenario_fails_before_rendering(fake_presets: list) -> None:
    with pytest.raises(ValueError, match="unknown scenario 'huge'"):
        gym.make("PlaceMatch-v0", scenario="huge")
    assert fake_presets == []


def test_interrupted_generation_resumes_in_partial(fake_presets: list, monkeypatch: pytest.MonkeyPatch) -> None:
    real = scenario._generate

    def crash(conf: dict, out_dir: Path, progress: bool) -> Path:
        out_dir.mkdir(parents=True)
        raise KeyboardInterrupt

    monkeypatch.setattr(scenario, "_generate", crash)
    with pytest.raises(KeyboardInterrupt):
        scenario.ensure_scenario("tiny", 0)
    final = scenario.scenario_dir("tiny", 0)
    assert not final.exists() and final.with_name(final.name + ".partial").is_dir()
    monkeypatch.setattr(scenario, "_generate", real)
    assert scenario.ensure_scenario("tiny", 0) == final and (final / "dataset.json").is_file()


def test_descriptor_cache(synthetic_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from scenes.dataset import load_dataset

    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "cache"))

    run = load_dataset(synthetic_dataset)["day"]
    a = scenario.run_descriptors(run, "hog")
    b = scenario.run_descriptors(run, "hog")
    assert isinstance(b, np.memmap) and np.array_equal(a, b)
    assert not b.flags.writeable
    fresh = scenario.run_descriptors(run, "hog", cache=False)
    assert np.array_equal(fresh, b)
    # another configuration is another entry, with its key recorded beside it
    c = scenario.run_descriptors(run, "hog", {"cell_size": 8})
    assert c.shape[1] != a.shape[1]
    metas = sorted(scenario.cache_root().glob("descriptors/day-hog-*.json"))
    assert len(metas) == 2
    with pytest.raises(ValueError, match="binary"):
        scenario.run_descriptors(run, "able")  # ABLE-M's bit-packed descriptor: not an observation
