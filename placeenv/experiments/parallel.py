"""Independent tasks -> results, in order: the one place the experiments fan out.

Every experiment is a list of independent tasks (scenario, seed, setting), each mapped by
a module-level function to its row(s); the reduce to tables is separate. Here the tasks
run over local processes with the shared data (the setups) sent once per worker.
"""
from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor
from typing import Any, Callable, Sequence

import numpy as np

from .errors import ExperimentError

_SHARED: dict[str, Any] = {}


def _init_worker(shared: dict[str, Any]) -> None:
    _SHARED.clear()
    _SHARED.update(shared)


def shared() -> dict[str, Any]:
    """The data :func:`run_parallel` gave every worker (and the parent, when run inline)."""
    return _SHARED


def resolve_workers(workers: int | None) -> int:
    """``None`` -> all cores; otherwise a positive integer."""
    if workers is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ExperimentError(f"workers must be a positive integer, got {workers!r}")
    return int(workers)


def run_parallel(fn: Callable[[Any], Any], tasks: Sequence[Any], *, workers: int | None = None,
                 shared_data: dict[str, Any] | None = None, desc: str = "settings", progress: bool = True) -> list[Any]:
    """``[fn(t) for t in tasks]`` over processes, in order; ``shared_data`` reaches every worker once.

    ``fn`` must be a module-level function; it reads the shared data with :func:`shared`.
    """
    from tqdm import tqdm

    n = min(resolve_workers(workers), max(1, len(tasks)))
    if n == 1:
        _init_worker(shared_data or {})
        return [fn(t) for t in tqdm(tasks, desc=desc, unit="setting", disable=not progress, leave=False)]
    with ProcessPoolExecutor(max_workers=n, initializer=_init_worker, initargs=(shared_data or {},)) as pool:
        return list(tqdm(pool.map(fn, tasks), total=len(tasks), desc=desc, unit="setting",
                         disable=not progress, leave=False))
