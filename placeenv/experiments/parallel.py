"""Independent tasks -> results, in order: the one place the experiments fan out.

Every experiment is a list of independent tasks (scenario, seed, setting), each mapped by
a module-level function to its row(s); the reduce to tables is separate. The tasks run on
a :class:`placematch_io.execution.Executor` -- local processes (``--workers``, the
default) or a Dask cluster (``--scheduler``) -- with the shared data (the setups) sent
once per worker, and every result kept in a :class:`~placematch_io.execution.TaskCache`
under the output folder, so an interrupted sweep resumes running only the missing tasks.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from placematch_io.execution import Executor, TaskCache, shared, source_fingerprint

from .errors import ExperimentError

__all__ = ["resolve_workers", "run_parallel", "shared", "task_cache", "CACHE_DIR", "CODE_PACKAGES"]

#: the per-task result cache's default folder, inside the experiment's output folder
CACHE_DIR = ".task-cache"
#: the code a task's result depends on: a change to any of its sources is a new cache key
CODE_PACKAGES = ("aligner", "scenes", "placeenv", "placematch_io")


def resolve_workers(workers: int | None) -> int:
    """``None`` -> all cores; otherwise a positive integer."""
    import os

    if workers is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ExperimentError(f"workers must be a positive integer, got {workers!r}")
    return int(workers)


def task_cache(out_dir: Path, conf: Any, cache_dir: Path | None = None) -> TaskCache:
    """The result cache of an experiment run: ``cache_dir`` or ``out_dir/.task-cache``, keyed
    on each task, the experiment's ``conf`` (the shared data comes from it) and the code."""
    folder = Path(cache_dir) if cache_dir is not None else Path(out_dir) / CACHE_DIR
    return TaskCache(folder, context=conf, code=source_fingerprint(*CODE_PACKAGES))


def run_parallel(fn: Callable[[Any], Any], tasks: Sequence[Any], *, workers: int | None = None,
                 shared_data: dict[str, Any] | None = None, desc: str = "settings", progress: bool = True,
                 executor: Executor | None = None, cache: TaskCache | None = None) -> list[Any]:
    """``[fn(t) for t in tasks]`` on ``executor`` (default: ``workers`` local processes), in order.

    ``fn`` must be a module-level function; it reads ``shared_data`` with :func:`shared`.
    With ``cache``, finished tasks are taken from it and new results written to it.
    """
    if executor is None:
        resolve_workers(workers)
        executor = Executor(workers=workers)
    with executor:
        return executor.map(fn, tasks, shared=shared_data, desc=desc, unit="setting", progress=progress, cache=cache)
