#!/usr/bin/env python
"""Benchmark of whole commands: each run as its own process, median of 5, with the breakdown.

The algorithm is a few percent of a command's wall time; the rest is interpreter start,
imports, image loading, descriptors and pictures. This times what a user waits for
(``placematch --help``; ``placematch align`` on Gardens Point, day_left against
day_right + night_right) and splits it with the timings the command records in
``alignment.json``. Targets (issue 16): ``--help`` < 0.15 s; align < 0.6 s.

    python scripts/bench_cli.py                  # this tree
    python scripts/bench_cli.py --before e9abff4  # and the same commands on another revision, side by side
"""
from __future__ import annotations

import argparse
import json
import os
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
#: the parts of ``alignment.json``'s "seconds", in pipeline order
PARTS = ("load", "descriptors", "cost_volume", "build", "solve", "surface", "outputs")


def commands(out: Path) -> dict[str, list[str]]:
    gp = [f"--test={GARDENS_POINT / 'day_left'}", f"--ref={GARDENS_POINT / 'day_right'}", f"--ref={GARDENS_POINT / 'night_right'}"]
    return {
        "placematch --help": ["--help"],
        "import aligner.commands.align": [],
        "align (default: velocity)": ["align", *gp, f"--out={out}"],
        "align --no-plot (default: velocity)": ["align", *gp, "--no-plot", f"--out={out}"],
        "align --formulation paper --k-max 5": ["align", *gp, "--formulation=paper", "--k-max=5", f"--out={out}"],
        "align --formulation paper --k-max 5 --no-plot": ["align", *gp, "--formulation=paper", "--k-max=5", "--no-plot", f"--out={out}"],
    }


def run_once(tree: Path, argv: list[str], out: Path) -> tuple[float, dict | None]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    cmd = [sys.executable, "-c", "import aligner.commands.align"] if not argv else [sys.executable, "-m", "placeenv.cli", *argv]
    t = time.perf_counter()
    done = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} in {tree}: exit {done.returncode}: {done.stderr.strip()[-300:]}")
    record = out / "alignment.json"
    seconds = json.loads(record.read_text())["seconds"] if argv[:1] == ["align"] and record.exists() else None
    return wall, seconds


def measure(tree: Path, argv: list[str], out: Path) -> dict | None:
    if "--no-plot" in argv and "--no-plot" not in (tree / "aligner" / "commands" / "align.py").read_text():
        return None  # that revision has no such flag
    walls, parts = [], []
    for _ in range(REPEATS):
        wall, seconds = run_once(tree, argv, out)
        walls.append(wall)
        if seconds is not None:
            parts.append(seconds)
    res = {"wall": statistics.median(walls)}
    for p in PARTS:
        vals = [s[p] for s in parts if p in s]
        if vals:
            res[p] = statistics.median(vals)
    if parts:
        res["in_command"] = statistics.median(s["total"] + s.get("outputs", 0.0) for s in parts)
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
        print(f"# bench_cli ({os.cpu_count()} cores; wall = median of {REPEATS} processes; parts = medians of "
              "the command's own alignment.json timings)\n")
        header = ["command", "tree", "wall (s)", "imports + start (s)", *PARTS, "target", "met"]
        rows = []
        for name, argv in commands(tmp / "out").items():
            for label, tree in trees.items():
                r = measure(tree, argv, tmp / "out")
                if r is None:
                    rows.append([name, label, "n/a", "", *[""] * len(PARTS), "", ""])
                    continue
                target = 0.15 if argv == ["--help"] else (0.6 if argv[:1] == ["align"] else None)
                start = r["wall"] - r["in_command"] if "in_command" in r else None
                rows.append([name, label, fmt(r["wall"]), fmt(start), *[fmt(r.get(p)) for p in PARTS],
                             f"< {target} s" if target else "", ("yes" if r["wall"] < target else "NO") if target else ""])
        print("| " + " | ".join(header) + " |")
        print("|" + "|".join("---" for _ in header) + "|")
        for row in rows:
            print("| " + " | ".join(row) + " |")
        print("\n`imports + start` = wall minus the time inside the command (interpreter, imports, argument checks, "
              "listing the folders). `outputs` = writing the CSV, JSON and PNGs.")
    return 0


if __name__ == "__main__":
    sys.exit(main())
