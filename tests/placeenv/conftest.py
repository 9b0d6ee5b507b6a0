"""Fixtures for the placeenv tests: a private cache and small synthetic datasets."""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from synthetic import make_dataset  # noqa: E402


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("placematch-cache")


@pytest.fixture(autouse=True)
def _private_cache(cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # tests never write into the user's ~/.cache
    monkeypatch.setenv("PLACEMATCH_CACHE", str(cache_dir))


@pytest.fixture(scope="session")
def synthetic_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """day/dusk/winter references (constant speed, different lengths) + a desynchronised night test."""
    return make_dataset(tmp_path_factory.mktemp("synthetic") / "ds")


@pytest.fixture(scope="session")
def synthetic_moderate(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """As :func:`synthetic_dataset` with a less noisy night: single frames are mostly right."""
    return make_dataset(tmp_path_factory.mktemp("synthetic-moderate") / "ds",
                        conditions={"night": {"gain": 0.35, "bias": 5.0, "noise": 7.0}})
