"""Generate a dataset: plan every run, render the missing ones, write ``dataset.json``.

``main(conf, out_dir)`` takes a configuration from :func:`scenes.presets.get_preset`:

1. :func:`scenes.plan.resolve` resolves and validates everything once (conditions,
   cameras, speed configs, route, world, size, frame cap) into a frozen
   :class:`~scenes.plan.DatasetPlan` (a plan given is used as it is), and the output
   folder is checked, so bad input fails with a message naming it before anything is
   rendered. Nothing below merges a default again.
2. :func:`plan_runs` computes each run's speed profile (shared when synchronised) and
   camera poses from the plan's resolved runs: the exact ground truth.
3. Runs already on disk are checked against their recorded generator config: equal ->
   skipped (resume), different -> :class:`GenerateError` naming the run; never an
   overwrite. Leftover ``.<run>.partial-*`` folders of interrupted runs are removed.
4. Frames are rendered in blocks by worker processes, each with its own renderer
   (``workers=1`` renders in this process), written into each run's temporary folder,
   and the run is renamed into place when its last block is done (see
   :class:`scenes.dataset.RunWriter`).
5. ``dataset.json`` (seed, full config, package versions, runs, test, synchronised) is
   written last, so a dataset folder without it is an unfinished generation that the
   loader refuses.

Same config -> byte-identical PNGs and CSVs, whatever the number of workers.
"""
from __future__ import annotations

import json
import os
import platform
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from . import camera as camera_mod
from . import speed as speed_mod
from .dataset import (DATASET_FILE, RUN_FILE, RunWriter, is_complete_run,
                      write_json_atomic)
from .frozen import thaw
from .plan import MAX_SIZE, MIN_SIZE, DatasetPlan, GenerateError, check_size, derive_seed, resolve  # noqa: F401
from .route import Route

BLOCK_FRAMES = 40  # frames per task: small enough for a smooth progress bar and balance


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


def check_out_dir(out_dir: Path) -> Path:
    """Create ``out_dir`` if needed and check that it is a writable folder."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise GenerateError(f"output folder {out} exists and is not a folder")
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


# --------------------------------------------------------------------------- rendering (workers)

_STATE: dict[str, Any] = {"world_key": None, "world": None, "scene_key": None, "scene": None}


def _init_worker(single_thread_gl: bool) -> None:
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    if single_thread_gl:
        # N processes on N cores: llvmpipe's own rasteriser threads would only contend
        os.environ.setdefault("LP_NUM_THREADS", "1")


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
    cached per process, so a run's blocks after the first cost only their frames.
    """
    import cv2

    from .render import SceneRenderer, gl_renderer_name

    world = _world(task["world"])
    key = json.dumps([task["condition"], task["camera"], task["size"], task["render"], task["world"]["seed"]], sort_keys=True)
    if _STATE["scene_key"] != key:
        _STATE.update(scene=None)
        _STATE.update(scene_key=key, scene=SceneRenderer(world, task["condition"], task["camera"], tuple(task["size"]),
                                                         seed=task["world"]["seed"], conf=task["render"]))
    scene = _STATE["scene"]
    out = Path(task["frames_dir"])
    for row in task["view"]:
        j, s, x, y, z, yaw, pitch, roll = row
        rgb = scene.render(s, np.array([x, y, z]), yaw, pitch, roll)
        path = out / f"{int(j):06d}.png"
        if not cv2.imwrite(str(path), np.ascontiguousarray(rgb[..., ::-1])):
            raise OSError(f"could not write frame {path}")
    return task["run"], len(task["view"]), gl_renderer_name()


# --------------------------------------------------------------------------- main

def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True) -> Path:
    """Generate (or resume) the dataset ``conf`` into ``out_dir``; returns the folder.

    Args:
        conf: a :class:`~scenes.plan.DatasetPlan` (:func:`scenes.plan.resolve`), or a full
            configuration (:func:`scenes.presets.get_preset`), resolved here.
        out_dir: the dataset folder (created if needed).
        workers: rendering processes; None = all cores; 1 = render in this process.
        progress: show a tqdm progress bar over frames.

    Raises:
        GenerateError: bad config or output folder, or a run on disk generated with a
            different config (named); raised before anything is rendered.
    """
    from tqdm import tqdm

    conf = resolve(conf)
    if workers is not None and (not _is_int(workers) or workers < 1):
        raise GenerateError(f"workers must be a positive integer, got {workers!r}")
    out = check_out_dir(Path(out_dir))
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
    for leftover in out.glob(".*.partial-*"):
        if any(leftover.name.startswith(f".{p.name}.partial-") for p in todo):
            shutil.rmtree(leftover, ignore_errors=True)  # an interrupted attempt at a run we redo

    gl_name = _render_runs(conf, todo, out, workers, progress, tqdm)
    if not ds_file.is_file():
        meta = {**dataset_meta, "versions": versions(), "renderer": gl_name, "generator": "scenes.generate"}
        write_json_atomic(ds_file, meta)
    return out


def _start_method() -> str:
    """``fork`` while this process holds no GL context (fast, and callers need no
    ``if __name__ == "__main__"`` guard); ``spawn`` once it does, since a forked child
    must not inherit a live EGL context."""
    from . import render

    if render._OFFSCREEN or "fork" not in __import__("multiprocessing").get_all_start_methods():
        return "spawn"
    return "fork"


def _render_runs(conf: dict[str, Any], todo: list[RunPlan], out: Path, workers: int | None, progress: bool, tqdm) -> str:
    if not todo:
        return "unknown"
    world_spec = {"seed": int(conf["seed"]), "route": conf["route"], "world": conf["world"]}
    writers: dict[str, RunWriter] = {}
    remaining: dict[str, int] = {}
    n_frames = {p.name: len(p.poses) for p in todo}
    tasks = []
    gl_name = "unknown"
    try:
        for plan in todo:
            w = RunWriter(out, plan.name, plan.meta)
            w.__enter__()
            w.set_poses(plan.poses)
            writers[plan.name] = w
            blocks = [plan.view[i:i + BLOCK_FRAMES] for i in range(0, len(plan.view), BLOCK_FRAMES)]
            remaining[plan.name] = len(blocks)
            for b in blocks:
                tasks.append({"run": plan.name, "view": b, "frames_dir": str(w.frames_dir), "world": world_spec,
                              "condition": plan.condition, "camera": plan.camera, "size": conf["size"],
                              "render": conf["render"]})
        n_workers = min(int(workers or os.cpu_count() or 1), len(tasks))
        total = sum(len(t["view"]) for t in tasks)
        with tqdm(total=total, unit="frame", desc=f"generate {conf.get('name', '')}".strip(), disable=not progress,
                  file=sys.stderr) as bar:
            def finished(run: str, n: int) -> None:
                bar.update(n)
                remaining[run] -= 1
                if remaining[run] == 0:
                    w = writers.pop(run)
                    w.adopt_frames(n_frames[run])
                    w.__exit__(None, None, None)  # rename into place: the run now exists

            if n_workers <= 1:
                for t in tasks:
                    run, n, gl_name = render_block(t)
                    finished(run, n)
            else:
                import multiprocessing
                from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

                ctx = multiprocessing.get_context(_start_method())
                with ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker, initargs=(True,)) as ex:
                    futures = [ex.submit(render_block, t) for t in tasks]
                    try:
                        pending = set(futures)
                        while pending:
                            got, pending = wait(pending, return_when=FIRST_EXCEPTION)
                            for f in futures:
                                if f in got:
                                    run, n, gl_name = f.result()
                                    finished(run, n)
                    except BaseException:
                        for f in futures:
                            f.cancel()
                        raise
    except BaseException:
        for w in writers.values():
            w.abort()
        raise
    return gl_name
