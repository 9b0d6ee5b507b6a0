"""Small generated scenarios for the controlled ablation tests, rendered once per session.

Both scenarios are :mod:`scenes` presets shrunk to test size (96x72 frames, a few hundred
metres) through the presets' own overrides, generated into a private cache:

- ``desync``: IIIT-H-like stop-and-go traffic, every run its own profile (desynchronised),
  200 m at ~1.8 m per frame; references ``noon`` (the test's condition, nearly) and
  ``winter`` (snow and bare trees: far from it), test ``afternoon``;
- ``sync``: Nordland-like, one constant 20 m/s profile for all four seasons
  (synchronised, 2.5 m per frame), 300 m; test ``winter``.

Tolerances follow the paper's: about three frames for the desynchronised runs (Gardens
Point's +-3 frames) and one frame for Nordland's (+-1 image).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from placeenv.experiments import Setup, prepare_setups

SCENARIOS: dict[str, dict[str, Any]] = {
    "desync": {
        "preset": "iiith-like", "seed": 0, "size": [96, 72],
        "overrides": {
            "route": {"length": 200.0},
            "speed": {"stops_per_km": 6.0},
            "runs": {"morning": None, "dusk": None,
                     "winter": {"condition": {"preset": "winter", "dynamic_seed": 5}, "camera": {"jitter_seed": 5}}},
        },
        "tolerance_m": 6.0,
    },
    "sync": {
        "preset": "nordland-like", "seed": 0, "size": [96, 72],
        "overrides": {"route": {"length": 300.0}},
        "tolerance_m": 3.0,
    },
}


@pytest.fixture(scope="session")
def experiments_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("placematch-experiments-cache")


@pytest.fixture(autouse=True)
def _private_cache(experiments_cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # tests never write into the user's ~/.cache
    monkeypatch.setenv("PLACEMATCH_CACHE", str(experiments_cache))


@pytest.fixture(scope="session")
def setups(experiments_cache: Path) -> dict[str, Setup]:
    """The two scenarios, generated and described with HOG (one core, no progress bars)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PLACEMATCH_CACHE", str(experiments_cache))
        return prepare_setups(SCENARIOS, feature="hog", workers=1, progress=False)
