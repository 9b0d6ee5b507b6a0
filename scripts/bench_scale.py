"""Local process pool vs a 2-worker Dask LocalCluster on the same work, side by side in one run.

    OPENBLAS_NUM_THREADS=1 python scripts/bench_scale.py [--workers 2] [--frames 120] [--sweep-frames 300]
                                                         [--repeats 3] [--noop 2000] [--out docs/results/scale]
    python scripts/bench_scale.py --sizing
    OPENBLAS_NUM_THREADS=1 python scripts/bench_scale.py --city 10000 100000 1000000 [--tile-frames 4096]
    OPENBLAS_NUM_THREADS=1 python scripts/bench_scale.py --agreement

Three measurements, each repeated with the two executors alternating (so both see the same
machine load; the ratios are the figures, not the seconds): wall time (median and best of
the repeats) and CPU seconds of every process involved, which other jobs on shared cores
disturb less:

1. **generation**: the demo preset's four runs, ``--frames`` frames each at 96x72, rendered
   by ``scenes.generate.main`` -- with the local pool (``--workers`` processes, per-frame
   progress; its start-up and each worker's world build are paid in the timing) and on a
   fresh LocalCluster of as many workers (started, and the project's modules loaded in its
   workers as the forked pool inherits them, before the clock; each worker builds its world
   and EGL context in the timing, as the pool's do). Target: cluster within 15 % of the
   local pool.
2. **sweep**: the k_max experiment's quick tasks (every k_max x method) on a demo dataset of
   ``--sweep-frames`` frames per run (rendered once, untimed) through ``run_parallel`` with
   an empty per-task cache, the setups sent once per worker.
3. **scheduler overhead per task**: ``--noop`` tasks that return at once, the wall time
   divided by their number, for the cluster and for the local pool.

Each cluster row of 1 and 2 is also run a second time on the same (kept) cluster, whose
workers then have their code, compiled kernels, worlds and EGL contexts: a cluster is
started once and serves many commands, while the local pool is made afresh by every command.

Writes ``scale.md`` and ``scale.json`` to ``--out`` and prints the table. ``--sizing``
instead measures the per-frame figures docs/SCALING.md sizes a city-scale study from
(``sizing.md``).

``--city M ...``: the default alignment beyond the whole-matrix limit, on the synthetic city
(:mod:`scenes.city`, D = 32): a test run of M frames against 4 references, localised in
tiles (:mod:`aligner.tiles`) on a fresh 2-worker LocalCluster per row; wall, CPU (this
process and every worker), peak RSS per worker, nodes per frame, accuracy on the exact
truth, and the growth exponent of wall and CPU between the rows (``city.md``/``city.json``).
``--agreement``: the beam search (forced by ``max_cells=0``) against the exact whole-matrix
search on every case of the suite (``aligner.suite.build_cases``): share of frames whose
pick differs, the two accuracies, energies (``agreement.md``/``agreement.json``).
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


def _generate(frames: int, out: Path, executor: Executor) -> None:
    from scenes.generate import main
    from scenes.presets import get_preset

    main(get_preset("demo", {"size": [96, 72], "frames": frames}), out, progress=False, executor=executor)


def _generate_dataset(frames: int, out: Path) -> Path:
    from scenes.generate import main
    from scenes.presets import get_preset

    return Path(main(get_preset("demo", {"size": [96, 72], "frames": frames}), out, progress=False))


def _sweep_parts(dataset: Path) -> tuple[Callable, list, dict]:
    from placeenv.experiments import kmax

    conf = copy.deepcopy(kmax.confs["quick"])
    conf["scenarios"] = {"demo": {"dataset": str(dataset), "tolerance_m": 6.0}}
    conf = kmax.check_conf(conf)
    data = kmax.prepare(conf, workers=1, progress=False)
    return kmax.run_task, kmax.make_tasks(conf, data), data


#: the modules this process has imported when the local pool forks its workers (which inherit
#: them): a cluster's workers import the same before the clock starts, as a kept cluster
#: does once for all its tasks
WARM = ("scenes.generate", "placeenv.experiments.kmax")


def warmed(ex: Executor) -> Executor:
    import importlib

    for name in WARM:
        ex.client.run(importlib.import_module, name)
    return ex


def _cpu() -> float:
    """CPU seconds (user + system) of this process and of its children that have ended."""
    import resource

    a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime


def _own_cpu() -> float:
    import resource

    a = resource.getrusage(resource.RUSAGE_SELF)
    return a.ru_utime + a.ru_stime


def measured(fn: Callable[[], Any], cluster: Executor | None = None) -> tuple[float, float]:
    """Wall and CPU seconds of ``fn()``: this process, the pool's processes (ended and reaped
    by then) or the cluster's live workers."""
    workers = (lambda: sum(cluster.client.run(_own_cpu).values())) if cluster is not None else (lambda: 0.0)
    c0, w0, t0 = _cpu(), workers(), time.perf_counter()
    fn()
    t = time.perf_counter() - t0
    return t, _cpu() - c0 + workers() - w0


def sizing(work: Path) -> str:
    """The per-frame figures docs/SCALING.md sizes a city-scale study from, measured here:
    PNG bytes of a generated 320x240 frame, decoding and HOG per frame, the default
    alignment's time per test frame and reference, and the networks' bytes per node."""
    import cv2
    import numpy as np

    from aligner.align import align
    from aligner.descriptors import get_extractor
    from aligner.network import estimate_memory
    from aligner.sequences import load_sequence
    from scenes.generate import main as generate
    from scenes.presets import get_preset

    t0 = time.perf_counter()
    ds = Path(generate(get_preset("stlucia-like", {"size": [320, 240], "frames": 150}), work / "sizing", workers=1,
                       progress=False))
    pngs = sorted(ds.glob("*/frames/*.png"))
    render_ms = 1e3 * (time.perf_counter() - t0) / len(pngs)
    png_kb = float(np.mean([p.stat().st_size for p in pngs])) / 1e3
    t0 = time.perf_counter()
    imgs = [cv2.imread(str(p)) for p in pngs]
    decode_ms = 1e3 * (time.perf_counter() - t0) / len(pngs)
    hog = get_extractor("hog")
    gray = np.stack([cv2.cvtColor(i, cv2.COLOR_BGR2GRAY) for i in imgs])
    hog(gray[:2])
    t0 = time.perf_counter()
    desc = hog(gray)
    hog_ms = 1e3 * (time.perf_counter() - t0) / len(gray)
    gp = ROOT.parent / "shared" / "data" / "gardens_point_walking"
    test = load_sequence(gp / "day_left", size=(320, 180))
    refs = [load_sequence(gp / r, size=(320, 180)) for r in ("day_right", "night_right")]
    td, rd = hog(test.images), [hog(r.images) for r in refs]
    align(td, rd)  # compiled kernels loaded
    t0 = time.perf_counter()
    res = align(td, rd)
    per_frame_ref = (time.perf_counter() - t0) / (len(td) * len(rd))
    band = int(res.k_max)
    rows = [
        ("generate, one process, stlucia-like 320x240 (world build included), per frame", f"{render_ms:.1f} ms"),
        ("PNG per 320x240 generated frame", f"{png_kb:.1f} kB"),
        ("decode one PNG (OpenCV)", f"{decode_ms:.2f} ms"),
        ("HOG per 320x240 frame", f"{hog_ms:.2f} ms, {desc.shape[1]} float32 = {4 * desc.shape[1] / 1e3:.1f} kB"),
        ("default align (velocity), Gardens Point 200 x 2 refs, per test frame and reference",
         f"{1e3 * per_frame_ref:.2f} ms (band ±{band})"),
        ("bytes per node, paper graph, coupled (check_memory estimate; measured 273-274 by bench_aligner)",
         f"{estimate_memory((5, 3000, 101), 'paper') / (5 * 3000 * 101):.0f} B"),
        ("bytes per node, paper graph, uncoupled",
         f"{estimate_memory((5, 3000, 101), 'paper', couple_references=False) / (5 * 3000 * 101):.0f} B"),
        ("bytes per node, chain DP (velocity default, per reference)",
         f"{estimate_memory((1, 3000, 101), 'exact', solver='dp') / (3000 * 101):.0f} B"),
    ]
    return "| figure | measured |\n|---|---|\n" + "\n".join(f"| {a} | {b} |" for a, b in rows) + "\n"


def _worker_rss_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def city_rows(sizes: list[int], work: Path, tile_frames: int, workers: int,
              out: Path | None = None) -> tuple[str, list[dict[str, Any]]]:
    """One row per test length: the city localised in tiles on a fresh LocalCluster (the
    table so far written to ``out`` after every row: a long last row may be cut short)."""
    import numpy as np

    from aligner.global_align import align_global
    from scenes import city

    rows = []
    for m in sizes:
        folder = city.generate({"test_frames": int(m)}, work / f"city-{m}", progress=True)
        test, refs, tpos, rpos = city.load(folder)
        with Executor(workers=workers, scheduler="local") as ex:
            ex.client.run(lambda: __import__("aligner.tiles") and None)
            wall, cpu = measured(lambda: rows.append(align_global(test, refs, max_cells=0, tile_frames=tile_frames, executor=ex)), ex)
            rss = sorted(ex.client.run(_worker_rss_mb).values())
        res = rows.pop()
        acc = city.accuracy(res.best_ref, res.best_frame, np.asarray(res.matched), tpos, rpos)
        beam = res.info["beam"]
        rows.append({"m": int(m), "refs": len(refs), "reference frames": int(sum(len(r) for r in refs)),
                     "tiles": len(beam["tiles"]), "wall s": wall, "cpu s": cpu, "peak rss per worker MB": rss,
                     "nodes per frame": beam["nodes_per_frame"], "coarse nodes": beam["coarse_nodes"],
                     "relocalisations": beam["relocalisations"], "accuracy": acc["accuracy"],
                     "matched accuracy": acc["matched_accuracy"], "search": res.info["search"]})
        print(f"city m={m}: {wall:.1f} s wall, {cpu:.1f} s CPU, rss {rss}, accuracy {acc['accuracy']:.4f}",
              file=sys.stderr)
        if out is not None:
            _city_figure(rows, out / "city.png")
            write_text_atomic(out / "city.md", _city_table(rows, tile_frames, workers))
            write_text_atomic(out / "city.json", json.dumps(rows, indent=2, sort_keys=True) + "\n")
    return _city_table(rows, tile_frames, workers), rows


def _city_figure(rows: list[dict[str, Any]], path: Path) -> None:
    """CPU and wall seconds against m (log-log, beside a slope-1 line), and nodes per frame."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from placematch_io import save_figure

    m = [r["m"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.loglog(m, [r["cpu s"] for r in rows], "o-", label="CPU s")
    a.loglog(m, [r["wall s"] for r in rows], "s--", label="wall s (shared cores)")
    a.loglog(m, [rows[0]["cpu s"] * x / m[0] for x in m], ":", color="grey", label="linear")
    a.set_xlabel("test frames m (4 references)")
    a.legend()
    b.semilogx(m, [r["nodes per frame"] for r in rows], "o-")
    b.set_ylim(0, None)
    b.set_xlabel("test frames m")
    b.set_ylabel("nodes per test frame")
    fig.suptitle("beam search in tiles on the synthetic city")
    fig.tight_layout()
    save_figure(fig, path)


def _city_table(rows: list[dict[str, Any]], tile_frames: int, workers: int) -> str:
    import math

    md = ["| m | references (frames) | tiles | wall s | CPU s | peak RSS per worker | nodes / frame | relocalisations "
          "| accuracy | matched accuracy |", "|" + "---:|" * 10]
    for r in rows:
        md.append(f"| {r['m']:,} | {r['refs']} ({r['reference frames']:,}) | {r['tiles']} | {r['wall s']:.1f} | "
                  f"{r['cpu s']:.1f} | {' / '.join(f'{x:.0f} MB' for x in r['peak rss per worker MB'])} | "
                  f"{r['nodes per frame']:.0f} | {r['relocalisations']} | {r['accuracy']:.4f} | "
                  f"{r['matched accuracy']:.4f} |")
    notes = []
    for a, b in zip(rows, rows[1:]):
        k = math.log(b["m"] / a["m"])
        notes.append(f"growth {a['m']:,} -> {b['m']:,}: wall x{b['wall s'] / a['wall s']:.2f} (exponent "
                     f"{math.log(b['wall s'] / a['wall s']) / k:.3f}), CPU exponent {math.log(b['cpu s'] / a['cpu s']) / k:.3f}, "
                     f"nodes per frame x{b['nodes per frame'] / a['nodes per frame']:.3f}")
    if len(rows) > 2:
        a, b = rows[0], rows[-1]
        k = math.log(b["m"] / a["m"])
        notes.append(f"growth {a['m']:,} -> {b['m']:,}: wall exponent {math.log(b['wall s'] / a['wall s']) / k:.3f}, "
                     f"CPU exponent {math.log(b['cpu s'] / a['cpu s']) / k:.3f} (target <= 1.1)")
    text = ("\n".join(md) + "\n\n" + "\n".join(f"- {n}" for n in notes) + "\n\n"
            f"Synthetic city (scenes.city, D = 32, seed 0), 4 references covering 100 / 70 / 70 / 80 % of the route, "
            f"a detour of 4 % of the test; tiles of {tile_frames} test frames, a fresh {workers}-worker LocalCluster "
            f"per row on {os.cpu_count()} shared cores (load average {os.getloadavg()[0]:.1f} when done). CPU s = this "
            "process (client, scheduler, nannies, the stitching) + every worker; peak RSS = each worker process's "
            "maximum resident set. Accuracy: a frame matched within 3 m of its place, or, off the route or where no "
            "reference covers it, not matched.\n")
    return text


def city_sample(m: int, k: int, work: Path, tile_frames: int, workers: int) -> tuple[str, dict[str, Any]]:
    """``k`` evenly spaced tiles of the ``m``-frame city, each exactly the task the whole run's
    tiling gives it (the whole run's memory maps, its centring and backgrounds), on a fresh
    LocalCluster: CPU per frame, peak RSS per worker and accuracy at that length, and the whole
    run's CPU extrapolated from them (tiles are independent: the run is their sum)."""
    import numpy as np

    from aligner import tiles
    from aligner.beam import CONFS as BEAM_CONFS
    from aligner.global_align import CANDIDATES, D_MAX, HIDDEN_COST, JUMP_COST, TOLERANCE, line_half_length
    from aligner.sequence_costs import SCALE
    from scenes import city

    t0 = time.perf_counter()
    folder = city.generate({"test_frames": int(m)}, work / f"city-{m}", progress=True)
    gen_s = time.perf_counter() - t0
    test, refs, tpos, rpos = city.load(folder)
    half = line_half_length(m, [len(r) for r in refs])
    kw = dict(half=half, d_max=D_MAX, hidden=int(round(HIDDEN_COST * SCALE)), jump=int(round(JUMP_COST * SCALE)),
              window=TOLERANCE, candidates=CANDIDATES + 2, conf=None)
    plan = tiles.plan(m, tile_frames, chunk=BEAM_CONFS["default"]["chunk"], half=half)
    pick = sorted({int(round(i)) for i in np.linspace(0, len(plan) - 1, k)})
    tasks = [(plan[i][0], plan[i][1], tiles.WARM_UP) for i in pick]
    data = {"test": tiles._spec(test), "refs": [tiles._spec(r) for r in refs], "kw": kw, "token": f"sample-{m}"}
    got: list[Any] = []
    with Executor(workers=workers, scheduler="local") as ex:
        wall, cpu = measured(lambda: got.extend(ex.map(tiles._tile_task, tasks, shared=data, desc="tiles")), ex)
        rss = sorted(ex.client.run(_worker_rss_mb).values())
    frames = sum(b - a for a, b, _ in tasks)
    offsets = np.cumsum([0] + [len(r) for r in refs])
    right = []
    for (a, b, _), (out, _) in zip(tasks, got):
        st = out["state"]
        ref = np.where(st >= 0, np.searchsorted(offsets, np.maximum(st, 0), side="right") - 1, -1)
        frame = np.where(st >= 0, st - offsets[np.maximum(ref, 0)], -1)
        acc = city.accuracy(ref, frame, st >= 0, tpos[a:b], rpos)
        right.append(acc["accuracy"] * (b - a))
    nodes = sum(s["nodes"] for _, s in got)
    row = {"m": int(m), "tiles run": len(tasks), "tiles": len(plan), "frames run": frames, "wall s": wall, "cpu s": cpu,
           "cpu per frame ms": 1e3 * cpu / frames, "extrapolated cpu s": cpu / frames * m,
           "peak rss per worker MB": rss, "nodes per frame": nodes / frames, "accuracy": sum(right) / frames,
           "generate s": gen_s, "reference frames": int(sum(len(r) for r in refs))}
    text = (f"| m | tiles run (of) | frames run | wall s | CPU s | CPU ms / frame | whole run CPU s (extrapolated) "
            f"| peak RSS per worker | nodes / frame | accuracy (tiles run) |\n|" + "---:|" * 10 + "\n"
            f"| {m:,} | {len(tasks)} ({len(plan)}) | {frames:,} | {wall:.1f} | {cpu:.1f} | {row['cpu per frame ms']:.2f} "
            f"| {row['extrapolated cpu s']:.0f} | {' / '.join(f'{x:.0f} MB' for x in rss)} | {row['nodes per frame']:.0f} "
            f"| {row['accuracy']:.4f} |\n\n"
            f"{len(tasks)} evenly spaced tiles of {tile_frames} frames of the {m:,}-frame city against 4 references "
            f"({row['reference frames']:,} frames), each the task the whole run's tiling gives it (warm-up included); "
            f"city generated in {gen_s:.0f} s; fresh {workers}-worker LocalCluster, load average "
            f"{os.getloadavg()[0]:.1f} when done.\n")
    return text, row


def agreement(work: Path, every: int = 1, sources: str | None = None) -> tuple[str, list[dict[str, Any]]]:
    """The beam search (forced) against the exact whole-matrix search on the suite's cases
    (every ``every``-th of them, in the suite's order: a spread over sources, kinds, halves)."""
    import numpy as np

    from aligner import suite
    from aligner.global_align import DEFAULT_DESCRIPTOR, align_global

    cases = (suite.build_cases(sources.split(",")) if sources else suite.build_cases())[::every]
    store = suite.DescriptorStore()
    rows = []
    for c in cases:
        t = store.get(c.source, c.test_run, DEFAULT_DESCRIPTOR)[c.test_index]
        r = [store.get(c.source, run, DEFAULT_DESCRIPTOR)[idx] for run, idx in zip(c.ref_runs, c.ref_index)]
        t0 = time.perf_counter()
        whole = align_global(t, r, keep_costs=False)
        t1 = time.perf_counter()
        beam = align_global(t, r, max_cells=0)
        t2 = time.perf_counter()
        differ = (whole.best_ref != beam.best_ref) | (whole.best_frame != beam.best_frame)
        path_differ = (whole.path_ref != beam.path_ref) | (whole.path_frame != beam.path_frame)
        rows.append({"case": c.name, "half": c.half, "frames": len(t), "pick differs": float(differ.mean()),
                     "path differs": float(path_differ.mean()), "accuracy whole": suite.accuracy(c, whole),
                     "accuracy beam": suite.accuracy(c, beam), "energy whole": whole.info["energy"],
                     "energy beam": beam.info["energy"], "seconds whole": t1 - t0, "seconds beam": t2 - t1})
        print(f"{c.name}: differs {differ.mean():.4f}, accuracy {rows[-1]['accuracy whole']:.3f} / "
              f"{rows[-1]['accuracy beam']:.3f}", file=sys.stderr)
    md = ["| case | frames | pick differs | accuracy whole | accuracy beam | energy beam - whole |",
          "|---|---:|---:|---:|---:|---:|"]
    md += [f"| {r['case']} | {r['frames']} | {r['pick differs']:.4f} | {r['accuracy whole']:.3f} | "
           f"{r['accuracy beam']:.3f} | {r['energy beam'] - r['energy whole']:.2f} |" for r in rows]
    frames = np.array([r["frames"] for r in rows], float)
    share = float(np.dot([r["pick differs"] for r in rows], frames) / frames.sum())
    worse = sum(r["energy beam"] > r["energy whole"] + 1e-9 for r in rows)
    text = ("\n".join(md) + "\n\n"
            f"{len(rows)} cases, {int(frames.sum()):,} test frames: the pick differs on {share:.4f} of the frames "
            f"(frame-weighted); mean accuracy whole {np.mean([r['accuracy whole'] for r in rows]):.4f}, beam "
            f"{np.mean([r['accuracy beam'] for r in rows]):.4f}; the beam's energy is above the exact optimum on "
            f"{worse} of {len(rows)} cases (a search error of the beam; never below it, the beam being a subset of "
            "the states). Beam forced with max_cells=0, its default configuration (aligner.beam.CONFS).\n")
    return text, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=2, help="local processes = LocalCluster workers (default 2)")
    ap.add_argument("--frames", type=int, default=120, help="frames per run of the generation (default 120)")
    ap.add_argument("--sweep-frames", type=int, default=300, help="frames per run of the sweep's dataset (default 300)")
    ap.add_argument("--repeats", type=int, default=3, help="alternating repeats of each measurement (default 3)")
    ap.add_argument("--noop", type=int, default=2000, help="no-op tasks for the overhead (default 2000)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "scale")
    ap.add_argument("--sizing", action="store_true", help="only the per-frame figures of docs/SCALING.md (sizing.md)")
    ap.add_argument("--city", type=int, nargs="+", metavar="M", help="the synthetic-city rows at these test lengths")
    ap.add_argument("--tile-frames", type=int, default=4096, help="tile length of the city rows (default 4096)")
    ap.add_argument("--sample-tiles", type=int, default=None, metavar="K",
                    help="with one --city M: run only K evenly spaced tiles of it (city-sample.md)")
    ap.add_argument("--agreement", action="store_true", help="the beam search against the whole-matrix one on the suite")
    ap.add_argument("--every", type=int, default=1, help="with --agreement: every N-th case of the suite (default 1)")
    ap.add_argument("--sources", default=None, help="with --agreement: the suite's sources (default all)")
    args = ap.parse_args(argv)
    if args.sample_tiles:
        text, row = city_sample(args.city[0], args.sample_tiles, Path(tempfile.mkdtemp(prefix="bench-city-")),
                                args.tile_frames, args.workers)
        print(text)
        write_text_atomic(args.out / "city-sample.md", text)
        write_text_atomic(args.out / "city-sample.json", json.dumps(row, indent=2, sort_keys=True) + "\n")
        return 0
    if args.city or args.agreement:
        work = Path(tempfile.mkdtemp(prefix="bench-city-"))
        text, rows = (city_rows(args.city, work, args.tile_frames, args.workers, args.out) if args.city
                      else agreement(work, args.every, args.sources))
        name = "city" if args.city else "agreement"
        print(text)
        write_text_atomic(args.out / f"{name}.md", text)
        write_text_atomic(args.out / f"{name}.json", json.dumps(rows, indent=2, sort_keys=True) + "\n")
        return 0
    if args.sizing:
        text = sizing(Path(tempfile.mkdtemp(prefix="bench-sizing-")))
        print(text)
        write_text_atomic(args.out / "sizing.md", text)
        return 0
    from placeenv.experiments import run_parallel
    from placematch_io.execution import TaskCache

    n = args.workers
    work = Path(tempfile.mkdtemp(prefix="bench-scale-"))
    os.environ.setdefault("PLACEMATCH_CACHE", str(work / "cache"))  # features of the sweep: cached once
    wall: dict[str, list[float]] = {}
    cpu: dict[str, list[float]] = {}

    def record(name: str, w: float, c: float) -> None:
        wall.setdefault(name, []).append(w)
        cpu.setdefault(name, []).append(c)

    starts = []
    for r in range(args.repeats):
        # generation: fresh executors each time, so no worker reuses a world built before
        record("gen local", *measured(lambda: _generate(args.frames, work / f"local-{r}", Executor(workers=n))))
        t0 = time.perf_counter()
        with Executor(workers=n, scheduler="local") as ex:
            starts.append(time.perf_counter() - t0)
            warmed(ex)
            record("gen cluster", *measured(lambda: _generate(args.frames, work / f"cluster-{r}", ex), ex))
            # the same work again on the kept cluster: its workers' worlds and EGL contexts are made
            record("gen warm", *measured(lambda: _generate(args.frames, work / f"warm-{r}", ex), ex))
        print(f"generation {r + 1}/{args.repeats}: local {wall['gen local'][-1]:.2f} s, "
              f"cluster {wall['gen cluster'][-1]:.2f} s", file=sys.stderr)
    # the sweep's own dataset, rendered once and not timed: long enough runs that a task is
    # an alignment of the size a real sweep runs (tenths of a second), not a few milliseconds
    sweep_ds = Path(_generate_dataset(args.sweep_frames, work / "sweep-data"))
    fn, tasks, data = _sweep_parts(sweep_ds)
    for r in range(args.repeats):
        record("sweep local", *measured(lambda: run_parallel(fn, tasks, shared_data=data, progress=False,
                                                             executor=Executor(workers=n),
                                                             cache=TaskCache(work / f"sl{r}"))))
        with Executor(workers=n, scheduler="local") as ex:
            warmed(ex)
            record("sweep cluster", *measured(lambda: run_parallel(fn, tasks, shared_data=data, progress=False,
                                                                   executor=ex, cache=TaskCache(work / f"sc{r}")), ex))
            record("sweep warm", *measured(lambda: run_parallel(fn, tasks, shared_data=data, progress=False,
                                                                executor=ex, cache=TaskCache(work / f"sw{r}")), ex))
            record("noop cluster", *measured(lambda: ex.map(noop, range(args.noop), progress=False), ex))
        record("noop local", *measured(lambda: Executor(workers=n).map(noop, range(args.noop), progress=False)))
        print(f"sweep {r + 1}/{args.repeats}: local {wall['sweep local'][-1]:.2f} s, "
              f"cluster {wall['sweep cluster'][-1]:.2f} s", file=sys.stderr)
    med = {k: statistics.median(v) for k, v in wall.items()}
    best = {k: min(v) for k, v in wall.items()}
    cmed = {k: statistics.median(v) for k, v in cpu.items()}

    def cells(key: str, amount: float, unit: str, cluster: str = "cluster") -> dict[str, str]:
        lo, cl = f"{key} local", f"{key} {cluster}"
        return {"local pool": f"{med[lo]:.2f} s ({amount / med[lo]:.1f} {unit}/s)",
                "LocalCluster": f"{med[cl]:.2f} s ({amount / med[cl]:.1f} {unit}/s)",
                "cluster / local (median wall)": f"{med[cl] / med[lo]:.3f}",
                "(best wall)": f"{best[cl] / best[lo]:.3f}",
                "(median CPU s)": f"{cmed[cl] / cmed[lo]:.3f} ({cmed[lo]:.1f} / {cmed[cl]:.1f})"}

    frames_total = 4 * args.frames
    rows = [
        {"work": f"generation: demo, 4 runs x {args.frames} frames at 96x72 ({frames_total // 40} tasks)",
         **cells("gen", frames_total, "frames")},
        {"work": "... the same again on the kept cluster (worlds and EGL contexts already made)",
         **cells("gen", frames_total, "frames", "warm")},
        {"work": f"sweep: the k_max experiment's {len(tasks)} tasks on 4 runs x {args.sweep_frames} frames",
         **cells("sweep", len(tasks), "tasks")},
        {"work": "... the same again on the kept cluster (code and compiled kernels loaded)",
         **cells("sweep", len(tasks), "tasks", "warm")},
        {"work": f"{args.noop} no-op tasks",
         "local pool": f"{1e3 * med['noop local'] / args.noop:.3f} ms per task",
         "LocalCluster": f"{1e3 * med['noop cluster'] / args.noop:.3f} ms per task",
         "cluster / local (median wall)": f"{med['noop cluster'] / med['noop local']:.1f}",
         "(best wall)": f"{best['noop cluster'] / best['noop local']:.1f}",
         "(median CPU s)": f"{cmed['noop cluster'] / cmed['noop local']:.1f} "
                           f"({cmed['noop local']:.1f} / {cmed['noop cluster']:.1f})"},
    ]
    cols = list(rows[0])
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    md += ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows]
    verdict = {f"{k} {c}": med[f"{k} {c}"] / med[f"{k} local"] <= TARGET_RATIO
               for k in ("gen", "sweep") for c in ("cluster", "warm")}
    load = os.getloadavg()[0]
    text = ("\n".join(md) + "\n\n"
            f"{n} workers on {os.cpu_count()} cores (load average {load:.1f} when done: the cores are shared, so "
            f"wall times move by tens of percent between repeats), {args.repeats} alternating repeats; CPU s = "
            "user + system of this process (client; a LocalCluster's scheduler and nannies run here too) and of "
            f"every worker process. LocalCluster start-up {statistics.median(starts):.2f} s, not in the timings "
            f"(a cluster is started once and kept; a local pool is made by every command). Target cluster / local "
            f"<= {TARGET_RATIO} (median wall), fresh cluster / kept cluster: generation "
            f"{'met' if verdict['gen cluster'] else 'NOT met'} / {'met' if verdict['gen warm'] else 'NOT met'}, sweep "
            f"{'met' if verdict['sweep cluster'] else 'NOT met'} / {'met' if verdict['sweep warm'] else 'NOT met'}.\n")
    print(text)
    write_text_atomic(args.out / "scale.md", text)
    write_text_atomic(args.out / "scale.json", json.dumps({"wall_seconds": wall, "cpu_seconds": cpu, "workers": n,
                                                           "frames_per_run": args.frames, "sweep_tasks": len(tasks),
                                                           "noop_tasks": args.noop, "cores": os.cpu_count(),
                                                           "cluster_start_seconds": starts},
                                                          indent=2, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
