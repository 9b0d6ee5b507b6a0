"""Tiles by place: a run's beam search cut into tiles of test frames, one task each on the executor.

A run longer than the whole-matrix search takes is searched by :mod:`aligner.beam` chunk
after chunk; its tiles are consecutive stretches of the test run (by frames, or, with
positions, by metres travelled: a tile is a stretch of place), each one task on
:class:`placematch_io.execution.Executor` (``--workers`` / ``--scheduler``), stitched into one
path (and so one ``matches.csv``) by :func:`aligner.beam.finish`.

Tile borders must not cost accuracy, so a tile is not searched as a run of its own:

- every tile reads the *whole* run's descriptors (memory-mapped ``.npy`` files are sent as
  their paths, so a worker reads only the rows its bands need): the centring and each
  row's background are the run's, so every band cell holds the untiled run's cost;
- a tile starts :data:`WARM_UP` chunks before its first frame (relocalising there, as the
  untiled search does at its start) and keeps only its own frames, so the hypotheses have
  settled by the tile's border; the chunk grid and routine relocalisations are the run's,
  so from there on the tile's chunks are the untiled search's chunks.

``tests/aligner/test_tiles.py`` holds tiled = untiled on 10^4 synthetic-city frames.
Bad tile lengths (shorter than two lines of the sequence costs, not a multiple of the beam
chunk) are refused with :class:`TileError` before any work.
"""
from __future__ import annotations

import os
import resource
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from .beam import BeamPath, BeamSearch, check_conf, finish

#: chunks each tile searches before its first frame (its hypotheses settle there)
WARM_UP = 2

CONFS: dict[str, dict[str, Any]] = {"default": {"tile_frames": 16_384, "warm_up": WARM_UP}}


class TileError(ValueError):
    """A tile plan that cannot be run; the message names the input and what is wrong."""


def plan(m: int, tile_frames: int, *, chunk: int, half: int, positions: np.ndarray | None = None,
         tile_m: float | None = None) -> list[tuple[int, int]]:
    """Tiles ``(start, stop)`` of a ``m``-frame test run: every ``tile_frames`` frames, or,
    with ``positions`` ((m,) arc length or (m, k) coordinates, NaN where unknown) and
    ``tile_m``, a new tile wherever the run has travelled another ``tile_m`` metres (its
    start snapped to the beam's chunk grid; tiles shorter than ``tile_frames`` are joined
    to the one before)."""
    line = 2 * int(half) + 1
    if isinstance(tile_frames, bool) or not isinstance(tile_frames, (int, np.integer)):
        raise TileError(f"--tile-frames must be an integer, got {tile_frames!r}")
    if tile_frames < 2 * line:
        raise TileError(f"--tile-frames {tile_frames} is shorter than two lines of the sequence costs "
                        f"(2 x {line} frames): a tile's border would cut every line through it")
    if tile_frames % chunk:
        raise TileError(f"--tile-frames {tile_frames} must be a multiple of the beam search's chunk ({chunk} frames)")
    if positions is None:
        starts = list(range(0, m, int(tile_frames)))
    else:
        pos = np.asarray(positions, dtype=np.float64)
        pos = pos[:, None] if pos.ndim == 1 else pos
        if len(pos) != m or pos.ndim != 2:
            raise TileError(f"positions: expected {m} rows (one per test frame), got shape {np.shape(positions)}")
        if tile_m is None or not float(tile_m) > 0:
            raise TileError(f"tiles by positions need a positive tile length in metres, got {tile_m!r}")
        step = np.linalg.norm(np.diff(pos, axis=0), axis=1)
        travelled = np.concatenate([[0.0], np.cumsum(np.where(np.isfinite(step), step, 0.0))])
        edges = np.searchsorted(travelled, np.arange(1, int(travelled[-1] // tile_m) + 1) * float(tile_m))
        starts = [0]
        for e in (int(x) // chunk * chunk for x in edges):
            if e - starts[-1] >= tile_frames and m - e >= tile_frames:
                starts.append(e)
    return [(a, starts[i + 1] if i + 1 < len(starts) else m) for i, a in enumerate(starts)]


def _spec(desc: Any) -> Any:
    """What a task gets for a run: a memory-mapped ``.npy`` file as its path (each worker
    maps it), anything else as its array."""
    name = getattr(desc, "filename", None)
    if isinstance(desc, np.memmap) and name and str(name).endswith(".npy"):
        probe = np.load(name, mmap_mode="r", allow_pickle=False)
        if probe.shape == desc.shape and probe.dtype == desc.dtype and probe.offset == desc.offset:
            return ("npy", str(name))
    return ("array", np.asarray(desc))


def _open(spec: Any) -> np.ndarray:
    kind, value = spec
    return np.load(value, mmap_mode="r", allow_pickle=False) if kind == "npy" else value


_SEARCH: dict[str, BeamSearch] = {}


def _tile_task(task: tuple[int, int, int]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    from placematch_io.execution import shared

    data = shared()
    key = data["token"]
    if key not in _SEARCH:  # one search (centring, backgrounds) per worker and run, kept across its tiles
        _SEARCH.clear()
        _SEARCH[key] = BeamSearch(_open(data["test"]), [_open(r) for r in data["refs"]], **data["kw"])
    search = _SEARCH[key]
    before = dict(search.stats)
    out = search.rows(*task)
    stats = {k: search.stats[k] - before[k] for k in ("chunks", "relocalisations", "researched", "nodes", "coarse_nodes")}
    stats["peak_chunk_cells"] = search.stats["peak_chunk_cells"]
    stats["worker"] = os.getpid()
    stats["worker_peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out, stats


def run_tiles(test_desc: np.ndarray, ref_descs: Sequence[np.ndarray], kw: dict[str, Any], tile_frames: int, *,
              executor: Any = None, positions: np.ndarray | None = None, tile_m: float | None = None,
              warm_up: int = WARM_UP, progress: bool = False) -> BeamPath:
    """The beam search of a run in tiles (module docstring) -> the run's :class:`aligner.beam.BeamPath`."""
    from placematch_io.execution import Executor

    conf = check_conf(kw.get("conf"), kw["half"], kw["d_max"])
    m = len(test_desc)
    tiles = plan(m, tile_frames, chunk=conf["chunk"], half=kw["half"], positions=positions, tile_m=tile_m)
    if isinstance(warm_up, bool) or not isinstance(warm_up, (int, np.integer)) or warm_up < 1:
        raise TileError(f"warm_up must be a positive number of chunks, got {warm_up!r}")
    data = {"test": _spec(test_desc), "refs": [_spec(r) for r in ref_descs], "kw": kw,
            "token": f"{os.getpid()}-{id(test_desc)}-{m}-{tile_frames}"}
    tasks = [(a, b, int(warm_up)) for a, b in tiles]
    ex = executor if executor is not None else Executor(workers=1)
    with ex:
        results = ex.map(_tile_task, tasks, shared=data, desc="tiles", unit="tile", progress=progress)
    stats: dict[str, Any] = {k: sum(r[1][k] for r in results)
                             for k in ("chunks", "relocalisations", "researched", "nodes", "coarse_nodes")}
    stats["peak_chunk_cells"] = max(r[1]["peak_chunk_cells"] for r in results)
    peaks: dict[int, float] = {}
    for _, s in results:
        peaks[s["worker"]] = max(peaks.get(s["worker"], 0.0), s["worker_peak_rss_mb"])
    stats["worker_peak_rss_mb"] = sorted(peaks.values())
    stats["tiles"] = [list(t) for t in tiles]
    stats["conf"] = dict(conf, tile_frames=int(tile_frames), warm_up=int(warm_up))
    return finish([r[0] for r in results], tuple(len(r) for r in ref_descs), kw["d_max"], kw["jump"], stats)


__all__ = ["TileError", "plan", "run_tiles", "CONFS", "WARM_UP"]
