"""A 2-worker Dask LocalCluster (processes) for the module, and a small dataset rendered by
the local pool (:func:`execution_helpers.small_conf`)."""
from __future__ import annotations

from pathlib import Path
from typing import Iterator

import pytest

from placematch_io.execution import Executor

from execution_helpers import small_conf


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
