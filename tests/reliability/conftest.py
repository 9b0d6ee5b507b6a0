"""Fixtures of the reliability tests (helpers live in reliability_helpers.py)."""
from __future__ import annotations

from pathlib import Path

import pytest

from reliability_helpers import write_frames


@pytest.fixture
def frames(tmp_path: Path) -> tuple[Path, Path]:
    """A 20-frame test folder and a 20-frame reference folder."""
    return write_frames(tmp_path / "test", 20, seed=0), write_frames(tmp_path / "ref", 20, seed=0)
