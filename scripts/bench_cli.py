#!/usr/bin/env python
"""Benchmark of whole commands: each run as its own process, median of 5, with the breakdown.

The algorithm is a few percent of a command's wall time; the rest is interpreter start,
imports, image loading, descriptors and pictures. This times what a user waits for
(``placematch --help``; ``placematch align`` on Gardens Point, day_left against
day_right + night_right) and splits it with the timings the command records in
``alignment.json``. Targets (issue 16): ``--help`` < 0.15 s; align < 0.6 s.

``align`` keeps every folder's descriptors in a cache (:class:`aligner.features.FeatureCache`);
each align command is timed three ways: *cold* (the cache emptied before every run: checks,
decoding, describing and storing), *warm* (the entries of the warm-up run read back: no
frame decoded) and ``--no-cache``. The cache lives in a temporary folder
(``PLACEMATCH_FEATURE_CACHE``), never the user's.

    python scripts/bench_cli.py                  # this tree
    python scripts/bench_cli.py --before e9abff4  # and the same commands on another revision, side by side
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GARDENS_POINT = ROOT.parent / "shared" / "data" / "gardens_point_walking"
if not GARDENS_POINT.is_dir():  # a worktree: shared/ sits beside the main checkout
    GARDENS_POINT = Path(os.environ.get("PLACEMATCH_SHARED", "/work/shared")) / "data" / "gardens_point_walking"
REPEATS = 5
#: the command's own timings (``alignment.json`` "seconds") shown as columns; the rest of
#: what it records (cost volume, network, solve, surface; coarse and fine passes of the
#: velocity formulation) is summed into "algorithm"
STAGES = ("load", "descriptors", "outputs")
TARGETS = {"--help": 0.15, "align": 0.6}


#: how an align command meets the descriptor cache: emptied before every run, filled by the
#: warm-up run, or turned off by ``--no-cache``
CACHE_MODES = ("cold", "warm", "off")


#: a label suffix -> environment of the command (the default: as a user runs it)
JIT_ALWAYS = ", PLACEMATCH_JIT=always"


def commands(out: Path) -> dict[str, tuple[list[str], str | None]]:
    """Every timed command: its arguments and its cache mode (None: not an align). A label
    ending in :data:`JIT_ALWAYS` runs with numba's kernels forced (what the default saves)."""
    gp = [f"--test={GARDENS_POINT / 'day_left'}", f"--ref={GARDENS_POINT / 'day_right'}", f"--ref={GARDENS_POINT / 'night_right'}"]
    aligns = {
        "align (default: velocity)": ["align", *gp, f"--out={out}"],
        "align --no-plot (default: velocity)": ["align", *gp, "--no-plot", f"--out={out}"],
        "align --formulation paper --k-max 5": ["align", *gp, "--formulation=paper", "--k-max=5", f"--out={out}"],
        "align --formulation paper --k-max 5 --no-plot": ["align", *gp, "--formulation=paper", "--k-max=5", "--no-plot", f"--out={out}"],
    }
    out_cmds: dict[str, tuple[list[str], str | None]] = {"placematch --help": (["--help"], None),
                                                         "import aligner.commands.align": ([], None)}
    for name, argv in aligns.items():
        for mode in CACHE_MODES:
            label = f"{name}, {mode} cache" if mode != "off" else f"{name} --no-cache"
            out_cmds[label] = (argv + (["--no-cache"] if mode == "off" else []), mode)
    out_cmds["align --no-plot (default: velocity), warm cache" + JIT_ALWAYS] = (aligns["align --no-plot (default: velocity)"], "warm")
    return out_cmds


def run_once(tree: Path, argv: list[str], out: Path, cache: Path, mode: str | None = None,
             timed: bool = True, jit: str | None = None) -> tuple[float, float, dict | None]:
    """Wall and CPU seconds (user + system, every thread) of one command, and its own timings
    (a timed run must have met the cache as its ``mode`` says)."""
    # bytecode is written (the first run of a tree is a warm-up): an installed package has
    # its .pyc files, and a tree without them would be timed compiling itself
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(tree)
    env["PLACEMATCH_FEATURE_CACHE"] = str(cache)
    env.pop("PLACEMATCH_JIT", None)
    env.pop("PLACEMATCH_NO_JIT", None)
    if jit:
        env["PLACEMATCH_JIT"] = jit
    if mode == "cold":
        shutil.rmtree(cache, ignore_errors=True)
    cmd = [sys.executable, "-c", "import aligner.commands.align"] if not argv else [sys.executable, "-m", "placeenv.cli", *argv]
    record = out / "alignment.json"
    record.unlink(missing_ok=True)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} in {tree}: exit {done.returncode}: {done.stderr.strip()[-300:]}")
    if argv[:1] != ["align"]:
        return wall, cpu, None
    written = json.loads(record.read_text())
    hits = (written.get("descriptor_cache") or {}).get("hits")
    if timed and hits is not None and all(hits) != (mode == "warm"):  # a row must time what its name says
        raise RuntimeError(f"{' '.join(argv)} in {tree} ({mode} cache): descriptor cache hits {hits}")
    return wall, cpu, written["seconds"]


def supported(tree: Path, argv: list[str]) -> bool:
    source = (tree / "aligner" / "commands" / "align.py").read_text()
    return all(flag not in argv or flag in source for flag in ("--no-plot", "--no-cache"))


def summarise(walls: list[float], cpus: list[float], parts: list[dict]) -> dict[str, float]:
    """Medians of the walls, CPU times and of every part; ``start`` = wall minus the time inside the command."""
    res = {"wall": statistics.median(walls), "cpu": statistics.median(cpus)}
    if parts:
        for p in STAGES:
            res[p] = statistics.median(s.get(p, 0.0) for s in parts)
        res["algorithm"] = statistics.median(
            s["total"] - s.get("load", 0.0) - s.get("descriptors", 0.0) for s in parts)
        res["start"] = statistics.median(w - s["total"] - s.get("outputs", 0.0) for w, s in zip(walls, parts))
    return res


def checkout(rev: str, into: Path) -> Path:
    tar = subprocess.run(["git", "-C", str(ROOT), "archive", rev], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(into)], input=tar, check=True)
    return into


def fmt(x: float | None) -> str:
    return "" if x is None else f"{x:.3f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--before", metavar="REV", help="also time the same commands on this git revision")
    args = ap.parse_args()
    if not (GARDENS_POINT / "day_left").is_dir():
        print(f"no Gardens Point at {GARDENS_POINT}", file=sys.stderr)
        return 2
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        trees = {"now": ROOT}
        if args.before:
            (tmp / "before").mkdir()
            trees[args.before] = checkout(args.before, tmp / "before")
        print(f"# bench_cli ({os.cpu_count()} cores; wall = median of {REPEATS} processes, the trees taking turns "
              "after one warm-up run each; parts = medians of the command's own alignment.json timings)\n")
        header = ["command", "tree", "wall (s)", "cpu (s)", "start (s)", *(f"{p} (s)" for p in STAGES), "algorithm (s)",
                  "before / now", "target", "met"]
        rows = []
        cache = tmp / "cache"
        for name, (argv, mode) in commands(tmp / "out").items():
            jit = "always" if name.endswith(JIT_ALWAYS) else None
            runnable = {label: tree for label, tree in trees.items() if supported(tree, argv)}
            walls: dict[str, list[float]] = {label: [] for label in runnable}
            cpus: dict[str, list[float]] = {label: [] for label in runnable}
            parts: dict[str, list[dict]] = {label: [] for label in runnable}
            for label, tree in runnable.items():
                run_once(tree, argv, tmp / "out", cache, mode, timed=False, jit=jit)  # warm-up: bytecode, numba's cache, the page cache, the descriptor cache
            for _ in range(REPEATS):  # side by side: the machine's load changes both alike
                for label, tree in runnable.items():
                    wall, cpu, seconds = run_once(tree, argv, tmp / "out", cache, mode, jit=jit)
                    walls[label].append(wall)
                    cpus[label].append(cpu)
                    if seconds is not None:
                        parts[label].append(seconds)
            res = {label: summarise(walls[label], cpus[label], parts[label]) for label in runnable}
            target = TARGETS.get(argv[0]) if argv else None
            for label in trees:
                if label not in res:
                    rows.append([name, label, "n/a", *[""] * (len(header) - 3)])
                    continue
                r = res[label]
                ratio = (f"{r['wall'] / res['now']['wall']:.2f}x" if label != "now" and "now" in res else "")
                rows.append([name, label, fmt(r["wall"]), fmt(r["cpu"]), fmt(r.get("start")), *[fmt(r.get(p)) for p in STAGES],
                             fmt(r.get("algorithm")), ratio, f"< {target} s" if target else "",
                             ("yes" if r["wall"] < target else "NO") if target else ""])
        print("| " + " | ".join(header) + " |")
        print("|" + "|".join("---" for _ in header) + "|")
        for row in rows:
            print("| " + " | ".join(row) + " |")
        load = os.getloadavg()
        print(f"\nLoad average during the run (1, 5, 15 min): {load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f} "
              f"on {os.cpu_count()} cores: with more runnable threads than cores, wall times grow and `cpu` "
              "(user + system seconds of all the command's threads) is the steadier measure of its work.")
        print("\n`start` = wall minus the time inside the command: interpreter, imports, argument checks (every "
              "frame's bytes are checked before any work), listing the folders. `outputs` = writing the CSV, the "
              "PNGs and the JSON (a revision that did not record it counts it in `start`). `algorithm` = cost "
              "volume, network, solve and surface, or the velocity formulation's passes. `before / now` = the "
              "other revision's wall over this tree's, measured in the same run. cold / warm / --no-cache: the descriptor "
              "cache emptied before every run / filled by the warm-up run / not used (a revision without the cache "
              "runs the same command in all three).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
