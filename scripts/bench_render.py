"""Rendering speed on a typical stlucia-like stretch: one process vs all workers, two sizes.

    python scripts/bench_render.py [--frames 150] [--sizes 320x240 640x480] [--workers N]

Every configuration runs in fresh processes (EGL + Mesa llvmpipe, as generation does),
after the world is built and a few warm-up frames, so the figures are frames rendered
per second of wall time: the scene drawn, read back and composited (sky, fog), and,
in the "+png" rows, also encoded and written as generation does. "per CPU-s" divides a
process's frames by its CPU time instead: the rate on an otherwise idle core, which the
wall-clock columns only show when nothing else runs on the machine. "1 process" pins
llvmpipe to one thread (LP_NUM_THREADS=1), as each generation worker does; "llvmpipe
threads" lets one process use Mesa's default rasteriser threads. Target (issue 3): at
least 40 frames/s per process at 320x240.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

TARGET_FPS = 40.0


def _worker(conf, run_name, size, rows, threads, write_png, barrier, queue) -> None:
    if threads is not None:
        os.environ["LP_NUM_THREADS"] = str(threads)
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
    import cv2
    import numpy as np

    from scenes.camera import resolve_camera
    from scenes.conditions import resolve_condition
    from scenes.render import SceneRenderer
    from scenes.route import Route
    from scenes.world import World

    seed = conf["seed"]
    world = World(Route(conf["route"], seed=seed), conf["world"], seed=seed)
    run = conf["runs"][run_name]
    cam = resolve_camera({**conf["camera"], **run["camera"]})
    scene = SceneRenderer(world, resolve_condition(run["condition"]), cam, size, seed=seed, conf=conf["render"])
    for r in rows[:5]:  # warm-up: shaders compiled, buffers uploaded
        scene.render(r[1], r[2:5], r[5], r[6], r[7])
    out = Path(tempfile.mkdtemp(prefix="bench-render-"))
    barrier.wait()
    t0, c0 = time.perf_counter(), time.process_time()
    for r in rows:
        rgb = scene.render(r[1], r[2:5], r[5], r[6], r[7])
        if write_png:
            cv2.imwrite(str(out / f"{int(r[0]):06d}.png"), np.ascontiguousarray(rgb[..., ::-1]))
    queue.put((len(rows), time.perf_counter() - t0, time.process_time() - c0))
    for p in out.iterdir():
        p.unlink()
    out.rmdir()


def measure(conf, run_name, size, rows, n_proc, threads, write_png) -> tuple[float, float, float]:
    """Frames/s over all processes (wall), the mean per process (wall), and frames per CPU
    second of a process (its own threads' time: what it achieves on an otherwise idle core)."""
    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(n_proc), ctx.Queue()
    parts = [rows[i::n_proc] for i in range(n_proc)]
    procs = [ctx.Process(target=_worker, args=(conf, run_name, size, parts[i], threads, write_png, barrier, queue))
             for i in range(n_proc)]
    for p in procs:
        p.start()
    results = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    total = sum(n for n, _, _ in results) / max(w for _, w, _ in results)
    per = sum(n / w for n, w, _ in results) / n_proc
    per_cpu = sum(n / c for n, _, c in results) / n_proc
    return total, per, per_cpu


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150, help="frames per configuration (default 150)")
    ap.add_argument("--sizes", nargs="+", default=["320x240", "640x480"])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="all workers (default: all cores)")
    ap.add_argument("--run", default="1210", help="stlucia-like run whose condition is drawn (default 1210, noon)")
    args = ap.parse_args()

    import numpy as np

    from scenes.generate import check_config, plan_runs
    from scenes.presets import get_preset

    conf = check_config(get_preset("stlucia-like"))
    plan = next(p for p in plan_runs(conf) if p.name == args.run)
    # a typical stretch: from a third of the way along, as many frames as asked
    start = int(np.searchsorted(plan.view[:, 1], conf["route"]["length"] / 3))
    rows = plan.view[start:start + args.frames]
    s0, s1 = rows[0, 1], rows[-1, 1]
    print(f"stlucia-like run {args.run} ({plan.condition['name']}), s = {s0:.0f}..{s1:.0f} m, "
          f"{len(rows)} frames per configuration; {os.cpu_count()} cores; workers = {args.workers}")
    print(f"load average before: {os.getloadavg()[0]:.2f} (other processes share these cores)")
    header = (f"{'size':>8}  {'configuration':<34} {'frames/s':>9} {'per process':>12} {'vs 1 process':>13}"
              f" {'per CPU-s':>10}")
    print(header)
    print("-" * len(header))
    verdicts = []
    for size_text in args.sizes:
        w, h = (int(v) for v in size_text.lower().split("x"))
        size = (w, h)
        configs = [
            ("1 process (1 llvmpipe thread)", 1, 1, False),
            ("1 process (1 thread) +png", 1, 1, True),
            ("1 process (llvmpipe threads)", 1, None, False),
            (f"{args.workers} workers (1 thread each)", args.workers, 1, False),
            (f"{args.workers} workers (1 thread each) +png", args.workers, 1, True),
        ]
        base = None
        for label, n_proc, threads, png in configs:
            total, per, per_cpu = measure(conf, args.run, size, rows, n_proc, threads, png)
            base = base if base is not None else total
            print(f"{size_text:>8}  {label:<34} {total:9.1f} {per:12.1f} {total / base:12.2f}x {per_cpu:10.1f}")
            if size == (320, 240) and n_proc == 1 and threads == 1 and not png:
                verdicts.append(per)
    if verdicts:
        ok = verdicts[0] >= TARGET_FPS
        print(f"\ntarget >= {TARGET_FPS:.0f} frames/s per process at 320x240: {verdicts[0]:.1f} -> {'met' if ok else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
