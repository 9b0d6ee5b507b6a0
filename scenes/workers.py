"""The worker side of ``generate``: rendering blocks of frames, in this process or a pool.

:func:`render_block` renders one block of one run (the world and the run's scene cached
per process); :func:`render_in_pool` runs blocks in worker processes that die with their
parent (``PR_SET_PDEATHSIG``) and ignore Ctrl-C, which the parent handles, and stops them
at once on any error or interrupt; :func:`render_on_cluster` runs the same blocks as Dask
tasks (:mod:`placematch_io.execution`), each worker keeping one EGL context on one thread. Planning, resuming and writing the dataset stay in
:mod:`scenes.generate`, which re-exports :func:`render_block`.
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

import placematch_io
from placematch_io.execution import WORKER_ENV, die_with_parent, kill_pool

from .dataset import write_frame
from .route import Route

_STATE: dict[str, Any] = {"world_key": None, "world": None, "scene_key": None, "scene": None,
                          "report": None, "parent": None}
#: the one thread of a Dask worker process that renders (see :func:`render_block_on_worker`)
_RENDER_THREAD: dict[str, Any] = {"pool": None}
_RENDER_LOCK = threading.Lock()

def _init_worker(single_thread_gl: bool, progress_queue: Any = None, parent: int | None = None) -> None:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    if single_thread_gl:
        # N processes on N cores: llvmpipe's own rasteriser threads would only contend
        os.environ.setdefault("LP_NUM_THREADS", "1")
    # Ctrl-C reaches the whole foreground process group; the parent handles it (and stops
    # the workers), so a worker neither dies mid-frame nor prints its own traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent is not None:
        _STATE["parent"] = parent
        die_with_parent(parent)
    if progress_queue is not None:
        _STATE["report"] = progress_queue.put


def _world(world_spec: dict[str, Any]):
    from .world import World

    key = json.dumps(world_spec, sort_keys=True)
    if _STATE["world_key"] != key:
        route = Route(world_spec["route"], seed=world_spec["seed"])
        _STATE.update(world_key=key, world=World(route, world_spec["world"], seed=world_spec["seed"]),
                      scene_key=None, scene=None)
    return _STATE["world"]


def render_block(task: dict[str, Any]) -> tuple[str, int, str]:
    """Render frames ``task["view"]`` of one run into ``task["frames_dir"]`` as PNGs.

    Runs in a worker process (or in this one); the world and the current run's scene are
    cached per process, so a run's blocks after the first cost only their frames. Every
    frame is written whole (temporary file + rename) and reported as soon as it is on disk
    (``task["id"]`` to the progress callback), so progress moves per frame and a kill loses
    at most the frames being rendered.
    """
    from .render import SceneRenderer, gl_renderer_name

    world = _world(task["world"])
    key = json.dumps([task["condition"], task["camera"], task["size"], task["render"], task["world"]["seed"]], sort_keys=True)
    if _STATE["scene_key"] != key:
        _STATE.update(scene=None)
        _STATE.update(scene_key=key, scene=SceneRenderer(world, task["condition"], task["camera"], tuple(task["size"]),
                                                         seed=task["world"]["seed"], conf=task["render"]))
    scene = _STATE["scene"]
    out = Path(task["frames_dir"])
    report: Callable[[Any], None] | None = _STATE["report"]
    for row in task["view"]:
        if _STATE["parent"] is not None and os.getppid() != _STATE["parent"]:
            os._exit(1)  # orphaned: nobody will collect this frame
        placematch_io.check_terminated()  # a SIGTERM that a GL call's bare except swallowed
        j, s, x, y, z, yaw, pitch, roll = row
        rgb = scene.render(s, np.array([x, y, z]), yaw, pitch, roll)
        write_frame(out / f"{int(j):06d}.png", rgb)
        if report is not None:
            report(task.get("id"))
    return task["run"], len(task["view"]), gl_renderer_name()


@contextlib.contextmanager
def reporting_here(frame_done: Callable[[Any], None]) -> Iterator[None]:
    """Report frames rendered by :func:`render_block` in this process to ``frame_done``."""
    _STATE["report"], _STATE["parent"] = frame_done, None
    try:
        yield
    finally:
        _STATE["report"] = None


def _start_method() -> str:
    """``fork`` while this process holds no GL context (fast, and callers need no
    ``if __name__ == "__main__"`` guard); ``spawn`` once it does, since a forked child
    must not inherit a live EGL context."""
    from . import render

    if render._OFFSCREEN or "fork" not in __import__("multiprocessing").get_all_start_methods():
        return "spawn"
    return "fork"

def render_in_pool(tasks: list[dict[str, Any]], n_workers: int, frame_done: Callable[[Any], None],
                   block_done: Callable[[int, str], None]) -> None:
    """Render ``tasks`` with ``n_workers`` processes: ``frame_done(task id)`` per frame on disk,
    ``block_done(task id, GL renderer)`` per finished block, in task order among those done together."""
    import multiprocessing
    import queue as queue_mod
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context(_start_method())
    progress_queue = ctx.Queue()
    ex = ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(True, progress_queue, os.getpid()))

    def drain() -> None:
        while True:
            try:
                frame_done(progress_queue.get_nowait())
            except queue_mod.Empty:
                return

    try:
        futures = {ex.submit(render_block, t): t["id"] for t in tasks}
        pending = set(futures)
        while pending:
            # FIRST_COMPLETED with a timeout: progress per frame, and every run finalised
            # as soon as its last block is in (FIRST_EXCEPTION waited for all of them)
            got, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            drain()
            for f in sorted(got, key=futures.get):
                _, _, gl = f.result()
                block_done(futures[f], gl)
        ex.shutdown(wait=True)
    except BaseException:
        # stop at once (waiting for the running blocks would keep Ctrl-C waiting for
        # minutes); the processes are gone before the caller tidies their partial frames
        kill_pool(ex)
        raise
    finally:
        progress_queue.close()


def render_block_on_worker(task: dict[str, Any]) -> tuple[str, int, str]:
    """:func:`render_block` as a Dask task: on one thread kept for the worker's life.

    An EGL context is current in the thread that made it, and a Dask worker may run its
    tasks on different threads; so every task of this process renders on the same
    dedicated thread, and the world, the scene and the OffscreenRenderer (one EGL
    context) made by the first task serve all the others.
    """
    from concurrent.futures import ThreadPoolExecutor

    for k, v in WORKER_ENV.items():  # before pyrender is first imported in this process
        os.environ.setdefault(k, v)
    with _RENDER_LOCK:
        if _RENDER_THREAD["pool"] is None:
            _RENDER_THREAD["pool"] = ThreadPoolExecutor(1, thread_name_prefix="placematch-render")
    return _RENDER_THREAD["pool"].submit(render_block, task).result()


def render_on_cluster(executor: Any, tasks: list[dict[str, Any]], block_done: Callable[[int, str], None],
                      progress_desc: str = "blocks") -> None:
    """Render ``tasks`` on ``executor``'s Dask cluster, one task per block (run, chunk of
    frames); the workers write the frames into each task's ``frames_dir`` (a folder every
    worker must see: shared storage), and ``block_done(task id, GL renderer)`` runs here as
    each block reports, so the caller finalises a run only when all its blocks are in. A
    lost worker's block is run again (Dask retries), which rewrites the same frames."""
    for i, (_, _, gl) in executor.as_completed(render_block_on_worker, tasks, desc=progress_desc, unit="block",
                                               progress=False):
        block_done(tasks[i]["id"], gl)


__all__ = ["render_block", "render_block_on_worker", "render_in_pool", "render_on_cluster", "reporting_here"]
