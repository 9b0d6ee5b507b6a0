"""Generate a dataset: plan every run, render the missing ones, write ``dataset.json``.

``main(conf, out_dir)`` takes a configuration from :func:`scenes.presets.get_preset`:

1. :func:`scenes.plan.resolve` resolves and validates everything once (conditions,
   cameras, speed configs, route, world, size, frame cap) into a frozen
   :class:`~scenes.plan.DatasetPlan` (a plan given is used as it is), and the output
   folder is checked, so bad input fails with a message naming it before anything is
   rendered. Nothing below merges a default again.
2. :func:`plan_runs` computes each run's speed profile (shared when synchronised) and
   camera poses from the plan's resolved runs: the exact ground truth.
3. The output folder is locked (a second generator is refused, naming the pid). Runs
   already on disk are checked against their recorded generator config: equal ->
   skipped (resume), different -> :class:`GenerateError` naming the run; never an
   overwrite. The frames of a run interrupted by a kill stay in ``.<run>.partial`` and
   are kept when it was started for the same config: only missing frames are rendered.
4. Frames are rendered in blocks by worker processes, each with its own renderer
   (``workers=1`` renders in this process), written one by one (each whole: temporary
   file + rename) into each run's partial folder, and each run is renamed into place as
   soon as its own last block is done (see :class:`scenes.dataset.RunWriter`). Workers
   die with the parent (``PR_SET_PDEATHSIG``) and ignore Ctrl-C, which the parent handles
   (the worker side is :mod:`scenes.workers`). With a Dask scheduler the same blocks are
   Dask tasks (retried when a worker is lost) and each run is finalised here when its
   last block reports.
5. ``dataset.json`` (seed, full config, package versions, runs, test, synchronised) is
   written last, so a dataset folder without it is an unfinished generation that the
   loader refuses.

Same config -> byte-identical PNGs and CSVs, whatever the number of workers or the cluster.
"""
from __future__ import annotations

import contextlib
import fcntl
import json
import os
import platform
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

import placematch_io
from placematch_io.execution import Executor

from . import camera as camera_mod
from . import speed as speed_mod
from .dataset import (DATASET_FILE, RUN_FILE, RunWriter, is_complete_run, is_no_space, is_our_partial, partial_runs,
                      write_json_atomic)
from .frozen import thaw
from .plan import (MAX_ROUTE_LENGTH, MAX_SIZE, MIN_SIZE, DatasetPlan, GenerateError,  # noqa: F401
                   check_route_extent, check_size, derive_seed, resolve)
from .route import Route
from .workers import render_block, render_in_pool, render_on_cluster, reporting_here

BLOCK_FRAMES = 40  # frames per task: small enough to balance the workers
#: a rendered PNG is about this fraction of its raw RGB bytes (measured on the presets: 0.1-0.3)
PNG_RATIO = 0.5
#: hidden file in an output folder naming the process that generates into it
PID_FILE = ".generate.pid"


# --------------------------------------------------------------------------- checking

def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def check_config(conf: dict[str, Any]) -> dict[str, Any]:
    """Validate a full configuration and return it normalised, as a plain (editable) dict.

    The checking is :func:`scenes.plan.resolve`'s; callers that go on to generate should
    keep the plan it returns instead.

    Raises:
        GenerateError (or the ValueError of the part at fault: ConditionError,
        CameraError, SpeedConfigError, RouteError, WorldError) naming the bad field.
    """
    return thaw(resolve(conf))


def _written_by_generate(out: Path) -> bool:
    """Does ``out`` hold a trace of a generation (its dataset.json, its lock's pid file, a
    complete run, a partial run)? Such a folder is resumed; any other non-empty one is the user's."""
    if (out / DATASET_FILE).is_file() or (out / PID_FILE).exists():
        return True
    return any(is_complete_run(p) or is_our_partial(p) for p in out.iterdir())


def check_out_dir(out_dir: Path, force: bool = False) -> Path:
    """Create ``out_dir`` if needed and check that it is a writable folder: not ``/``, and
    not a non-empty folder no generation wrote, unless ``force``."""
    out = Path(out_dir)
    try:
        placematch_io.refuse_broken_link(out, "output folder")  # a link loop, a dangling link: named
    except OSError as e:
        raise GenerateError(str(e)) from None
    if out.exists() and not out.is_dir():
        raise GenerateError(f"output folder {out} exists and is not a folder")
    if out.resolve() == Path(out.resolve().anchor):
        raise GenerateError(f"output folder {out} is the root of the file system; choose a folder for the dataset")
    if out.is_dir() and not force:
        try:
            entries = sorted(p.name for p in out.iterdir())
        except OSError as e:
            raise GenerateError(f"output folder {out} cannot be listed: {e.strerror or e}") from None
        if entries and not _written_by_generate(out):
            shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
            raise GenerateError(f"output folder {out} is a non-empty folder that no generate wrote ({shown}); "
                                "choose a new or empty folder, or give --force to generate beside those files")
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise GenerateError(f"output folder {out} is not writable: {e.strerror or e}") from e
    return out


# --------------------------------------------------------------------------- planning

@dataclass
class RunPlan:
    """Everything needed to render one run, and its exact ground truth."""

    name: str
    condition: dict[str, Any]
    camera: dict[str, Any]
    profile: Any  # scenes.speed.SpeedProfile
    poses: np.ndarray  # (n, 8): POSE_FIELDS
    view: np.ndarray  # (n, 8): frame, s, x, y, z, yaw, pitch, roll for the renderer
    record: dict[str, Any]  # what determines this run (compared on resume)

    @property
    def meta(self) -> dict[str, Any]:
        """The run.json content (RunWriter adds name, num_frames, complete)."""
        return {
            "condition": self.condition,
            "camera": self.camera,
            "speed": self.profile.to_dict(),
            "generator": self.record,
        }


def _canonical(x: Any) -> Any:
    return json.loads(json.dumps(x, sort_keys=True, default=_json_default))


def _json_default(o: Any) -> Any:
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def plan_runs(conf: DatasetPlan | dict[str, Any]) -> list[RunPlan]:
    """Speed profiles and camera poses of every run (no rendering), from the plan's resolved runs."""
    plan = resolve(conf)  # a plan is used as it is
    seed = int(plan["seed"])
    route = Route(plan["route"], seed=seed)
    plans = []
    shared = None
    for spec in plan.run_specs:
        if plan["synchronised"] and shared is not None:
            profile = shared
        else:
            profile = speed_mod.make_profile(spec.speed, route.length, float(plan["fps"]), spec.speed_seed,
                                             max_frames=plan["frames"])
            shared = profile if plan["synchronised"] else None
        s = np.asarray(profile.s, dtype=float)
        p = camera_mod.camera_poses(route, s, spec.camera, seed)
        n = len(s)
        idx = np.arange(n, dtype=float)
        poses = np.column_stack([idx, profile.t, s, p["xyz"], p["yaw"], p["lateral"]])
        view = np.column_stack([idx, s, p["xyz"], p["yaw"], p["pitch"], p["roll"]])
        record = _canonical({
            "seed": seed, "size": plan["size"], "fps": plan["fps"], "frames": plan["frames"],
            "synchronised": plan["synchronised"], "route": plan["route"], "world": plan["world"],
            "render": plan["render"], "condition": spec.condition, "camera": spec.camera,
            "speed_conf": spec.speed, "speed_seed": spec.speed_seed,
        })
        plans.append(RunPlan(spec.name, spec.condition, spec.camera, profile, poses, view, record))
    return plans


def _diff(a: Any, b: Any, path: str = "") -> str | None:
    """The first dotted path where two JSON values differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}{k} (only in {'the new config' if k in b else 'the recorded config'})"
            d = _diff(a[k], b[k], f"{path}{k}.")
            if d:
                return d
        return None
    if a != b:
        return f"{path.rstrip('.')}: recorded {json.dumps(a)[:80]}, new {json.dumps(b)[:80]}"
    return None


def versions() -> dict[str, str]:
    """Versions of the packages that determine the output."""
    from importlib import metadata

    out = {"python": platform.python_version()}
    for pkg in ("placematch", "numpy", "scipy", "trimesh", "pyrender", "PyOpenGL", "opencv-python-headless",
                "highway-env", "gymnasium", "matplotlib"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = "not installed"
    return out


# --------------------------------------------------------------------------- locking

@contextlib.contextmanager
def output_lock(out: Path) -> Iterator[None]:
    """Hold an exclusive lock on the output folder (``flock`` on the folder itself) for the
    whole generation; a second generator gets a :class:`GenerateError` "in use by pid N".

    The lock dies with its holder (kill -9 included), so a stale lock never blocks a
    resume; the pid file only names the holder in the message and is removed at the end.
    """
    fd = os.open(out, os.O_RDONLY | os.O_DIRECTORY)
    pid_file = out / PID_FILE
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = None
            for _ in range(20):  # the holder writes its pid just after taking the lock
                try:
                    holder = int(pid_file.read_text().strip())
                    break
                except (OSError, ValueError):
                    time.sleep(0.05)
            who = f"pid {holder}" if holder else "another process"
            raise GenerateError(f"output folder {out} is in use by {who} (another generate is writing there): "
                                "wait for it to finish or use another --out") from None
        placematch_io.write_text_atomic(pid_file, f"{os.getpid()}\n")
        try:
            yield
        finally:
            pid_file.unlink(missing_ok=True)
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def check_disk_space(out: Path, plans: list[RunPlan], size: list[int]) -> None:
    """Refuse a generation whose frames would not fit on the disk of ``out`` (estimated)."""
    frames = sum(len(p.poses) for p in plans)
    need = int(frames * size[0] * size[1] * 3 * PNG_RATIO)
    free = shutil.disk_usage(out).free
    if need > free:
        raise GenerateError(f"no space left for this dataset in {out}: {frames} frames of {size[0]}x{size[1]} need "
                            f"about {human_bytes(need)}, {human_bytes(free)} are free")


def human_bytes(n: float) -> str:
    """``3_000_000`` -> ``"3.0 MB"``: a unit that keeps the digits that matter (never "0.00 GB")."""
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{int(n)} bytes"


# --------------------------------------------------------------------------- main

def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True,
         scheduler: str | None = None, executor: Executor | None = None, force: bool = False) -> Path:
    """Generate (or resume) the dataset ``conf`` into ``out_dir``; returns the folder.

    Args:
        conf: a :class:`~scenes.plan.DatasetPlan` (:func:`scenes.plan.resolve`), or a full
            configuration (:func:`scenes.presets.get_preset`), resolved here.
        out_dir: the dataset folder (created if needed); locked while generating.
        workers: rendering processes; None = all cores; 1 = render in this process.
        progress: show a tqdm progress bar over frames (per block on a cluster).
        scheduler: a Dask scheduler address or ``"local"`` (see
            :mod:`placematch_io.execution`): render on that cluster, one task per block of
            frames, the workers writing into ``out_dir`` (shared storage for a cluster of
            several machines); the client finalises each run when all its blocks report.
        executor: an :class:`~placematch_io.execution.Executor` to use instead of
            ``workers``/``scheduler`` (e.g. one shared by the command's other steps).
        force: generate into a non-empty folder that no generation wrote (its files are kept).

    Raises:
        GenerateError: bad config or output folder, the folder in use by another
            generator, or a run on disk generated with a different config (named);
            raised before anything is rendered.
    """
    from tqdm import tqdm

    conf = resolve(conf)
    if workers is not None and (not _is_int(workers) or workers < 1):
        raise GenerateError(f"workers must be a positive integer, got {workers!r}")
    if executor is None:
        executor = Executor(workers=workers, scheduler=scheduler)
    out = check_out_dir(Path(out_dir), force)
    # the scheduler is reached (or the LocalCluster started) before any run folder is touched
    with output_lock(out), executor:
        return _generate_locked(conf, out, executor, progress, tqdm)


def _generate_locked(conf: dict[str, Any], out: Path, executor: Executor, progress: bool, tqdm) -> Path:
    plans = plan_runs(conf)

    dataset_meta = _canonical({
        "seed": conf["seed"], "config": conf, "runs": list(conf["runs"]), "test": conf["test"],
        "synchronised": conf["synchronised"], "size": conf["size"], "fps": conf["fps"],
        "route_length": float(conf["route"]["length"]),
    })
    done: set[str] = set()
    for plan in plans:
        folder = out / plan.name
        if is_complete_run(folder):
            recorded = json.loads((folder / RUN_FILE).read_text()).get("generator")
            d = _diff(recorded, plan.record)
            if d is not None:
                raise GenerateError(
                    f"run {plan.name!r} in {out} was generated with a different config ({d}); "
                    f"not overwriting it: use another --out or delete {folder}")
            done.add(plan.name)
        elif folder.exists():
            raise GenerateError(f"{folder} exists but is not a complete run; not overwriting it: delete it to regenerate")
    ds_file = out / DATASET_FILE
    if ds_file.is_file():
        try:
            recorded = json.loads(ds_file.read_text())
        except ValueError as e:
            raise GenerateError(f"{ds_file} is not valid JSON: {e}") from e
        d = _diff({k: recorded.get(k) for k in dataset_meta}, dataset_meta)
        if d is not None:
            raise GenerateError(f"{ds_file} records a different dataset ({d}); not overwriting it: use another --out")
    todo = [p for p in plans if p.name not in done]
    check_disk_space(out, todo, conf["size"])
    keep = {f".{p.name}.partial" for p in todo}  # resumed by RunWriter when its config matches
    for leftover in partial_runs(out):
        if leftover.name not in keep:
            shutil.rmtree(leftover, ignore_errors=True)  # an interrupted attempt at a finished or old run

    gl_name = _render_runs(conf, todo, out, executor, progress, tqdm)
    if not ds_file.is_file():
        meta = {**dataset_meta, "versions": versions(), "renderer": gl_name, "generator": "scenes.generate"}
        write_json_atomic(ds_file, meta)
    return out


def _render_runs(conf: dict[str, Any], todo: list[RunPlan], out: Path, executor: Executor, progress: bool, tqdm) -> str:
    """Render the missing frames of every run in ``todo``; each run is renamed into place
    as soon as its own frames are done (not when every run is)."""
    if not todo:
        return "unknown"
    world_spec = {"seed": int(conf["seed"]), "route": conf["route"], "world": conf["world"]}
    writers: dict[str, RunWriter] = {}
    remaining: dict[str, int] = {}
    n_frames = {p.name: len(p.poses) for p in todo}
    tasks: list[dict[str, Any]] = []
    state = {"gl": "unknown"}
    try:
        for plan in todo:
            w = RunWriter(out, plan.name, plan.meta, resume=True)
            w.__enter__()
            w.set_poses(plan.poses)
            writers[plan.name] = w
            missing = set(w.missing_frames(n_frames[plan.name]))
            rows = plan.view[[int(r[0]) in missing for r in plan.view]]
            blocks = [rows[i:i + BLOCK_FRAMES] for i in range(0, len(rows), BLOCK_FRAMES)]
            remaining[plan.name] = len(blocks)
            for b in blocks:
                # absolute: a cluster's workers need not share this process's working folder
                tasks.append({"id": len(tasks), "run": plan.name, "view": b, "frames_dir": str(w.frames_dir.absolute()),
                              "world": world_spec, "condition": plan.condition, "camera": plan.camera,
                              "size": conf["size"], "render": conf["render"]})
        total = sum(n_frames.values())
        todo_frames = sum(len(t["view"]) for t in tasks)
        with tqdm(total=total, initial=total - todo_frames, unit="frame", disable=not progress, file=sys.stderr,
                  desc=f"generate {conf.get('name', '')}".strip()) as bar:
            reported = [0] * len(tasks)

            def frame_done(task_id: Any) -> None:
                if task_id is not None and reported[task_id] < len(tasks[task_id]["view"]):
                    reported[task_id] += 1
                    bar.update(1)

            def finalise(run: str) -> None:
                w = writers.pop(run)
                w.adopt_frames(n_frames[run])
                w.__exit__(None, None, None)  # rename into place: the run now exists

            def block_done(task_id: int, gl: str) -> None:
                state["gl"] = gl
                task = tasks[task_id]
                bar.update(len(task["view"]) - reported[task_id])  # frames whose report is still queued
                reported[task_id] = len(task["view"])
                remaining[task["run"]] -= 1
                if remaining[task["run"]] == 0:
                    finalise(task["run"])

            for run in [r for r, n in remaining.items() if n == 0]:
                finalise(run)  # every frame was already on disk (a resumed run)
            n_workers = executor.local_workers(len(tasks))
            if executor.is_cluster and tasks:
                render_on_cluster(executor, tasks, block_done)
            elif n_workers <= 1:
                with reporting_here(frame_done):
                    for t in tasks:
                        _, _, gl = render_block(t)  # looked up here: tests replace generate.render_block
                        block_done(t["id"], gl)
            elif tasks:
                render_in_pool(tasks, n_workers, frame_done, block_done)
    except Exception as e:
        stop = placematch_io.pending_stop()
        if stop is None and is_no_space(e):
            # a full disk: the whole frames stay, as after a signal, so that the same command
            # after freeing space renders only the rest (the error names the device)
            _keep_for_resume(writers)
            raise
        if stop is None:
            for w in writers.values():
                w.abort()
            raise
        # a SIGTERM or Ctrl-C that a library (PyOpenGL's bare excepts) turned into its own
        # error: still a stop, so its partial runs are kept as below, not dropped as after a failure
        _keep_for_resume(writers)
        raise stop from None
    except BaseException:
        # Ctrl-C, SIGTERM: partial runs stay on disk and the next run with the same config
        # resumes them; only a frame write the signal cut short is dropped
        _keep_for_resume(writers)
        raise
    return state["gl"]


def _keep_for_resume(writers: dict[str, RunWriter]) -> None:
    for w in writers.values():
        w.discard_temporaries()
