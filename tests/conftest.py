"""Shared fixtures: the real data (read-only) and a headless environment."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("MPLBACKEND", "Agg")
# Every test of a compiled kernel runs the kernel: the default (auto) would run the numpy
# twins on a test's small inputs (same results, but then the kernels would go untested).
# tests/aligner/test_jit.py tests auto itself.
os.environ.setdefault("PLACEMATCH_JIT", "always")

ROOT = Path(__file__).resolve().parents[1]
GARDENS_POINT = ROOT.parent / "shared" / "data" / "gardens_point_walking"


@pytest.fixture(scope="session")
def gardens_point() -> Path:
    """The Gardens Point Walking folder (read-only; tests never write there)."""
    if not (GARDENS_POINT / "day_left").is_dir():
        pytest.fail(f"real data missing: {GARDENS_POINT} (see ../shared/data/README.md)")
    return GARDENS_POINT


@pytest.fixture(autouse=True)
def _own_descriptor_cache(tmp_path_factory: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch) -> Path:
    """Every test its own empty descriptor cache: a command's result never depends on what
    an earlier test (or the user's ~/.cache) stored, and nothing is written outside tmp."""
    folder = tmp_path_factory.mktemp("feature-cache")
    monkeypatch.setenv("PLACEMATCH_FEATURE_CACHE", str(folder))
    return folder
