"""Local process pool vs a 2-worker Dask LocalCluster on the same work, side by side in one run.

    OPENBLAS_NUM_THREADS=1 python scripts/bench_scale.py [--workers 2] [--frames 120] [--repeats 3]
                                                         [--noop 2000] [--out docs/results/scale]

Three measurements, each repeated with the two executors alternating (so both see the same
machine load; the ratio of medians is the figure, not the seconds):

1. **generation**: the demo preset's four runs, ``--frames`` frames each at 96x72, rendered
   by ``scenes.generate.main`` -- with the local pool (``--workers`` processes, per-frame
   progress; its start-up and each worker's world build are paid in the timing) and on a
   fresh LocalCluster of as many workers (started, and the project's modules loaded in its
   workers as the forked pool inherits them, before the clock; each worker builds its world
   and EGL context in the timing, as the pool's do). Target: cluster within 15 % of the
   local pool.
2. **sweep**: the k_max experiment's tasks (every k_max x method on that dataset) through
   ``run_parallel`` with an empty per-task cache, the setups sent once per worker.
3. **scheduler overhead per task**: ``--noop`` tasks that return at once, the wall time
   divided by their number, for the cluster and for the local pool.

Writes ``scale.md`` and ``scale.json`` to ``--out`` and prints the table.
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from placematch_io import write_text_atomic  # noqa: E402
from placematch_io.execution import Executor  # noqa: E402

TARGET_RATIO = 1.15


def noop(x: Any) -> Any:
    return x


def _generate(frames: int, out: Path, executor: Executor) -> float:
    from scenes.generate import main
    from scenes.presets import get_preset

    conf = get_preset("demo", {"size": [96, 72], "frames": frames, "route": {"length": 260.0}})
    t0 = time.perf_counter()
    main(conf, out, progress=False, executor=executor)
    return time.perf_counter() - t0


def _sweep_parts(dataset: Path) -> tuple[Callable, list, dict]:
    from placeenv.experiments import kmax

    conf = copy.deepcopy(kmax.confs["quick"])
    conf["scenarios"] = {"demo": {"dataset": str(dataset), "tolerance_m": 6.0}}
    conf = kmax.check_conf(conf)
    data = kmax.prepare(conf, workers=1, progress=False)
    return kmax.run_task, kmax.make_tasks(conf, data), data


#: what the parent has imported when the local pool forks its workers: a cluster's workers
#: load the same before the clock starts (a kept cluster loads it once for all its tasks)
WARM = ("scenes.generate", "placeenv.experiments.kmax")


def warmed(ex: Executor) -> Executor:
    import importlib

    for name in WARM:
        ex.client.run(importlib.import_module, name)
    return ex


def _timed(fn: Callable[[], Any]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2, help="local processes = LocalCluster workers (default 2)")
    ap.add_argument("--frames", type=int, default=120, help="frames per run of the generation (default 120)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating repeats of each measurement (default 3)")
    ap.add_argument("--noop", type=int, default=2000, help="no-op tasks for the overhead (default 2000)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "scale")
    args = ap.parse_args(argv)
    from placeenv.experiments import run_parallel
    from placematch_io.execution import TaskCache

    n = args.workers
    work = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    os.environ.setdefault("PLACEMATCH_CACHE", str(work / "cache"))  # features of the sweep: cached once
    times: dict[str, list[float]] = {k: [] for k in ("gen local", "gen cluster", "sweep local", "sweep cluster",
                                                     "noop local", "noop cluster", "cluster start")}
    dataset = None
    for r in range(args.repeats):
        # generation: fresh executors each time, so no worker reuses a world built before
        times["gen local"].append(_generate(args.frames, work / f"local-{r}", Executor(workers=n)))
        t0 = time.perf_counter()
        with Executor(workers=n, scheduler="local") as ex:
            times["cluster start"].append(time.perf_counter() - t0)
            times["gen cluster"].append(_generate(args.frames, work / f"cluster-{r}", warmed(ex)))
        dataset = work / "local-0"
        print(f"generation {r + 1}/{args.repeats}: local {times['gen local'][-1]:.2f} s, "
              f"cluster {times['gen cluster'][-1]:.2f} s", file=sys.stderr)
    fn, tasks, data = _sweep_parts(dataset)
    for r in range(args.repeats):
        with Executor(workers=n) as ex:
            times["sweep local"].append(_timed(lambda: run_parallel(
                fn, tasks, shared_data=data, progress=False, executor=ex, cache=TaskCache(work / f"sl{r}"))))
        with Executor(workers=n, scheduler="local") as ex:
            warmed(ex)
            times["sweep cluster"].append(_timed(lambda: run_parallel(
                fn, tasks, shared_data=data, progress=False, executor=ex, cache=TaskCache(work / f"sc{r}"))))
            times["noop cluster"].append(_timed(lambda: ex.map(noop, range(args.noop), progress=False)) / args.noop)
        with Executor(workers=n) as ex:
            times["noop local"].append(_timed(lambda: ex.map(noop, range(args.noop), progress=False)) / args.noop)
        print(f"sweep {r + 1}/{args.repeats}: local {times['sweep local'][-1]:.2f} s, "
              f"cluster {times['sweep cluster'][-1]:.2f} s", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in times.items()}
    frames_total = 4 * args.frames
    rows = [
        {"work": f"generation: demo, 4 runs x {args.frames} frames at 96x72 ({frames_total // 40} tasks)",
         "local pool": f"{med['gen local']:.2f} s ({frames_total / med['gen local']:.1f} frames/s)",
         "LocalCluster": f"{med['gen cluster']:.2f} s ({frames_total / med['gen cluster']:.1f} frames/s)",
         "cluster / local": f"{med['gen cluster'] / med['gen local']:.3f}"},
        {"work": f"sweep: k_max experiment's {len(tasks)} tasks, setups sent once per worker",
         "local pool": f"{med['sweep local']:.2f} s ({len(tasks) / med['sweep local']:.1f} tasks/s)",
         "LocalCluster": f"{med['sweep cluster']:.2f} s ({len(tasks) / med['sweep cluster']:.1f} tasks/s)",
         "cluster / local": f"{med['sweep cluster'] / med['sweep local']:.3f}"},
        {"work": f"overhead per no-op task ({args.noop} tasks)",
         "local pool": f"{1e3 * med['noop local']:.3f} ms", "LocalCluster": f"{1e3 * med['noop cluster']:.3f} ms",
         "cluster / local": f"{med['noop cluster'] / med['noop local']:.1f}"},
    ]
    cols = list(rows[0])
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    md += ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows]
    verdict = {k: med[f"{k} cluster"] / med[f"{k} local"] <= TARGET_RATIO for k in ("gen", "sweep")}
    text = ("\n".join(md) + "\n\n"
            f"{n} workers on {os.cpu_count()} cores, median of {args.repeats} alternating repeats; LocalCluster "
            f"start-up {med['cluster start']:.2f} s (not in the timings: a cluster is started once and kept). "
            f"Target cluster / local <= {TARGET_RATIO}: generation {'met' if verdict['gen'] else 'NOT met'}, "
            f"sweep {'met' if verdict['sweep'] else 'NOT met'}.\n")
    print(text)
    write_text_atomic(args.out / "scale.md", text)
    write_text_atomic(args.out / "scale.json", json.dumps({"seconds": times, "median": med, "workers": n,
                                                           "frames_per_run": args.frames, "sweep_tasks": len(tasks),
                                                           "noop_tasks": args.noop, "cores": os.cpu_count()},
                                                          indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
