"""A 2-worker Dask LocalCluster (processes) for the module, and a small dataset rendered by the local pool.

The dataset is the demo preset shrunk to 48x36 frames and 80 frames per run (two blocks of
40 per run: eight generation tasks over four runs), so a worker can be killed while it
renders and every test stays within seconds.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import pytest

from placematch_io.execution import Executor
from scenes.presets import get_preset

FRAMES = 80
SIZE = [48, 36]
LENGTH = 140.0  # metres: enough for FRAMES frames of every run


def small_conf() -> dict:
    return get_preset("demo", {"size": SIZE, "frames": FRAMES, "route": {"length": LENGTH}})


def files(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` by relative path (hidden ones too: none may be left)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def cluster() -> Iterator[Executor]:
    """A LocalCluster of 2 worker processes (one thread each), started as ``--scheduler local`` does."""
    with Executor(workers=2, scheduler="local") as ex:
        yield ex


@pytest.fixture(scope="module")
def address(cluster: Executor) -> str:
    return cluster.client.scheduler.address


@pytest.fixture(scope="module")
def local_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small dataset rendered by today's local pool (2 processes): the reference output."""
    from scenes.generate import main

    return Path(main(small_conf(), tmp_path_factory.mktemp("local") / "ds", workers=2, progress=False))
