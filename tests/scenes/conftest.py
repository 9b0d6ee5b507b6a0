"""Generated datasets shared by the scenes tests (each generated once per session).

Sizes are small where the property under test does not depend on them.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from scenes.generate import main as generate
from scenes.presets import get_preset

DEMO_SIZE = [96, 72]


@pytest.fixture(scope="session")
def demo_conf() -> dict:
    """The demo preset at a small size (every other field as the preset says)."""
    return get_preset("demo", {"size": DEMO_SIZE})


@pytest.fixture(scope="session")
def demo_dataset(demo_conf: dict, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The demo preset rendered in this process."""
    return generate(demo_conf, tmp_path_factory.mktemp("demo1") / "ds", workers=1, progress=False)


@pytest.fixture(scope="session")
def iiith_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two desynchronised stop-and-go runs on a short route, tiny frames."""
    conf = get_preset("iiith-like", {"size": [48, 36], "route": {"length": 300.0},
                                     "runs": {"noon": None, "dusk": None}})
    return generate(conf, tmp_path_factory.mktemp("iiith") / "ds", workers=1, progress=False)


@pytest.fixture(scope="session")
def twin_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Synchronised runs: "a" and "b" share condition and camera, "c" has another jitter."""
    same = {"condition": {"preset": "day", "dynamic_seed": 7}, "camera": {"jitter_seed": 5}}
    conf = get_preset("demo", {
        "size": [64, 48], "synchronised": True, "route": {"length": 80.0},
        "runs": {"day": None, "dusk": None, "winter": None, "night": None,
                 "a": same, "b": same,
                 "c": {"condition": {"preset": "day", "dynamic_seed": 7}, "camera": {"jitter_seed": 6}}},
        "test": "b",
    })
    return generate(conf, tmp_path_factory.mktemp("twin") / "ds", workers=1, progress=False)
