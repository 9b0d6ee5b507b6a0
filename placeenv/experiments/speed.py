"""Experiment 5: the aligner's time against N, m and k_max, and the paper's Table II rows.

Inputs are :func:`placeenv.experiments.synthetic_runs` descriptors (a smooth random-walk
world sampled along per-run speed profiles with stops, so the costs have a real volume's
structure) of HOG's length at 320x180 (5184), seeded. For every (N, m, k_max) the stages
are timed separately, best of ``repeats``:

- ``cost_s``: the cost volume, eq. (1);
- ``build_s`` / ``solve_s``: the flow network and the max flow (for ``solver="auto"``
  at N = 1 this is the exact chain DP, :mod:`aligner.dp`);
- ``surface_s``: reading the matching surface and the global best matches (IV-D);
- ``matching_s`` = cost + surface, what the paper's Table II calls "image matching" (it
  excludes the max flow); ``total_s`` everything.

Table II also lists SeqSLAM's and ABLE-M's matching time at (N, m) = (1, 400); they are
timed here on descriptors of their own kinds and lengths (64x32 thumbnails; LDB bits),
searching the whole reference as published.

Timings contend for the cores, so ``--workers`` defaults to 1 here (one size at a time);
more workers finish sooner and measure worse. BLAS runs on one thread
(``OPENBLAS_NUM_THREADS=1`` unless set, by ``scripts/experiment_speed.py`` before numpy loads): on a shared machine a second BLAS thread spins
while another process holds the core, which made one cost volume take 1 s instead of 0.02 s.
(:mod:`scripts.report` runs this script as a subprocess for that reason.) Only this experiment's numbers are not
reproducible byte for byte (they are times); the inputs are.

    .venv/bin/python scripts/experiment_speed.py --conf quick --out /tmp/speed
    .venv/bin/python scripts/experiment_speed.py --conf report   # docs/results/speed/
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from aligner.align import align_costs
from aligner.costs import cost_volume
from placeenv.experiments.tables import fig
from placematch_io.execution import Executor

from placeenv.experiments import (
    ExperimentError,
    markdown_table,
    run_parallel,
    save_figure,
    synthetic_runs,
    write_results,
    write_text_atomic,
)

#: the paper's Table II (seconds; "matching" excludes the max flow, "with max flow" from the text of V-E)
PAPER_TABLE_II = {
    (1, 400): {"seqslam": 0.09, "ablem": 0.01, "matching": 0.37, "with_maxflow": 0.67},
    (2, 600): {"seqslam": None, "ablem": None, "matching": 0.64, "with_maxflow": 1.38},
}

confs: dict[str, dict[str, Any]] = {
    # CI scale: small descriptors, one repeat, a few sizes (seconds in total)
    "quick": {
        "seed": 0,
        "dim": 512,
        "repeats": 1,
        "solvers": ["auto"],
        "table2": [[1, 400, 5], [2, 600, 5]],
        "sweeps": {"N": {"values": [1, 2, 3], "m": 200, "k_max": 10},
                   "m": {"values": [100, 200, 400], "N": 2, "k_max": 10},
                   "k_max": {"values": [5, 10, 20], "N": 2, "m": 200}},
        "baselines": True,
    },
    # the report: HOG's length at 320x180, best of 3, the paper's sizes and St Lucia's (5, 900, 50)
    "report": {
        "seed": 0,
        "dim": 5184,
        "repeats": 3,
        "solvers": ["auto", "maxflow"],
        "table2": [[1, 400, 5], [2, 600, 5], [5, 900, 50]],
        "sweeps": {"N": {"values": [1, 2, 3, 4, 5], "m": 600, "k_max": 20},
                   "m": {"values": [200, 400, 800, 1600], "N": 2, "k_max": 20},
                   "k_max": {"values": [5, 10, 20, 50, 100], "N": 2, "m": 600}},
        "baselines": True,
    },
}

STAGES = ("cost_s", "build_s", "solve_s", "surface_s")
#: one line style per solver, the same in every panel
SOLVER_STYLE = {"maxflow": "-", "dp": ":", "scipy": "--", "networkx": "-."}


def check_conf(conf: dict[str, Any]) -> dict[str, Any]:
    """Validate a configuration before any work (errors name the bad entry)."""
    need = {"seed", "dim", "repeats", "solvers", "table2", "sweeps", "baselines"}
    missing = need - set(conf)
    if missing:
        raise ExperimentError(f"speed conf: missing key(s) {sorted(missing)}")
    if int(conf["repeats"]) < 1 or int(conf["dim"]) < 1:
        raise ExperimentError("speed conf: repeats and dim must be >= 1")
    from aligner.solvers import SOLVERS

    bad = [s for s in conf["solvers"] if s not in SOLVERS]
    if bad:
        raise ExperimentError(f"speed conf: unknown solver(s) {bad}; choose from {SOLVERS}")
    for N, m, k in conf["table2"]:
        if N < 1 or m < 2 or k < 1:
            raise ExperimentError(f"speed conf: table2 size {(N, m, k)} needs N >= 1, m >= 2, k_max >= 1")
    for name, sw in conf["sweeps"].items():
        if name not in ("N", "m", "k_max"):
            raise ExperimentError(f"speed conf: unknown sweep {name!r} (N, m or k_max)")
    return conf


def sizes(conf: dict[str, Any]) -> list[tuple[str, int, int, int]]:
    """Every (experiment, N, m, k_max) to time, in order, without repeats."""
    out = [("table2", int(N), int(m), int(k)) for N, m, k in conf["table2"]]
    for name, sw in conf["sweeps"].items():
        for v in sw["values"]:
            p = {"N": sw.get("N"), "m": sw.get("m"), "k_max": sw.get("k_max"), name: v}
            out.append((f"vs {name}", int(p["N"]), int(p["m"]), int(p["k_max"])))
    return out


def best_of(fn, repeats: int) -> tuple[float, Any]:
    best, out = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def run_task(task: tuple[str, int, int, int, dict[str, Any]]) -> list[dict[str, Any]]:
    """One task: time one (N, m, k_max) with every solver (one row per solver)."""
    exp, N, m, k_max, conf = task
    descs, _ = synthetic_runs(N + 1, m, int(conf["dim"]), seed=int(conf["seed"]))
    reps = int(conf["repeats"])
    t_cost, cost = best_of(lambda: cost_volume(descs[0], descs[1:], k_max), reps)
    rows = []
    done: set[str] = set()
    for solver in conf["solvers"]:
        from aligner.solvers import resolve_solver

        concrete = resolve_solver(solver, N)
        if concrete in done:  # "auto" is "maxflow" for N > 1: time it once
            continue
        done.add(concrete)
        best: dict[str, float] | None = None
        for _ in range(reps):
            a = align_costs(cost, eta=0.01, formulation="paper", solver=solver)
            sec = a.info["seconds"]
            if best is None or sum(sec.values()) < sum(best.values()):
                best, used = dict(sec), a.solver
        row = {"experiment": exp, "N": N, "m": m, "k_max": k_max, "nodes": N * m * (2 * k_max + 1),
               "solver": used, "cost_s": t_cost, "build_s": best["build"], "solve_s": best["solve"],
               "surface_s": best["surface"]}
        row["matching_s"] = row["cost_s"] + row["surface_s"]
        row["total_s"] = sum(row[s] for s in STAGES)
        rows.append(row)
    return rows


def time_baselines(conf: dict[str, Any]) -> list[dict[str, Any]]:
    """SeqSLAM's and ABLE-M's matching time at Table II's sizes, on descriptors of their kinds."""
    from aligner.baselines import get_baseline
    from aligner.descriptors import get_extractor

    rng = np.random.default_rng(int(conf["seed"]))
    thumb = get_extractor("seqslam")
    tw, th = thumb.conf["size"]
    able = get_extractor("able")
    bits = able(np.zeros((1, 64, 64), np.uint8)).shape[1]
    rows = []
    for N, m in ((1, 400), (2, 600)):
        x = [127.0 + np.round(rng.standard_normal((m, tw * th))).astype(np.float32) for _ in range(N + 1)]
        b = [rng.integers(0, 256, (m, bits), dtype=np.uint8) for _ in range(N + 1)]
        for name, data, dconf in (("seqslam", x, {"descriptor": "seqslam"}),
                                  ("ablem", b, {"descriptor": "able", "descriptor_conf": {}})):
            t, out = best_of(lambda: get_baseline(name).match(data[0], data[1:], dconf), int(conf["repeats"]))
            rows.append({"method": name, "N": N, "m": m, "matching_s": out.info["match_seconds"], "wall_s": t})
    return rows


def table2_rows(rows: list[dict[str, Any]], base: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Our Table II next to the paper's, with ratios ours / paper."""
    out = []
    for r in rows:
        if r["experiment"] != "table2":
            continue
        paper = PAPER_TABLE_II.get((r["N"], r["m"]), {})
        row = {"N": r["N"], "m": r["m"], "k_max": r["k_max"], "solver": r["solver"],
               "matching (ours)": r["matching_s"], "matching (paper)": paper.get("matching"),
               "with max flow (ours)": r["total_s"], "with max flow (paper)": paper.get("with_maxflow")}
        row["ours / paper"] = (r["total_s"] / paper["with_maxflow"]) if paper.get("with_maxflow") else None
        for b in base:
            if (b["N"], b["m"]) == (r["N"], r["m"]):
                row[f"{b['method']} (ours)"] = b["matching_s"]
                row[f"{b['method']} (paper)"] = paper.get(b["method"])
        out.append(row)
    return out


def plot(rows: list[dict[str, Any]], conf: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sweeps = list(conf["sweeps"])
    fig, axes = plt.subplots(1, len(sweeps), figsize=(4.0 * len(sweeps), 3.2), squeeze=False)
    labels = {"cost_s": "cost volume", "build_s": "network build", "solve_s": "max flow / DP",
              "surface_s": "surface", "total_s": "total"}
    for ax, name in zip(axes[0], sweeps):
        sw = conf["sweeps"][name]
        solvers = list(dict.fromkeys(r["solver"] for r in rows if r["experiment"] == f"vs {name}"))
        for solver in solvers:
            ls = SOLVER_STYLE.get(solver, "-.")
            sel = [r for r in rows if r["experiment"] == f"vs {name}" and r["solver"] == solver]
            xs = [r[name] for r in sel]
            for key, colour in zip(("total_s", *STAGES), ("k", "tab:blue", "tab:orange", "tab:red", "tab:green")):
                ax.plot(xs, [r[key] for r in sel], marker="o", ms=3, color=colour, ls=ls,
                        label=f"{labels[key]} ({solver})" if name == sweeps[0] else None)
        fixed = ", ".join(f"{k}={v}" for k, v in sw.items() if k != "values")
        ax.set_title(f"time vs {name} ({fixed})", fontsize=9)
        ax.set_xlabel(name)
        ax.set_ylabel("seconds")
        ax.set_yscale("log")
        ax.grid(alpha=0.3)
    fig.legend(loc="lower center", ncol=5, fontsize=7, frameon=False, bbox_to_anchor=(0.5, -0.12))
    fig.suptitle(f"Aligner stage times (synthetic descriptors, D = {conf['dim']}, best of {conf['repeats']})", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path, dpi=72)


COLUMNS = ("experiment", "N", "m", "k_max", "nodes", "solver", "cost_s", "build_s", "solve_s", "surface_s",
           "matching_s", "total_s")


def make_tasks(conf: dict[str, Any]) -> list[tuple[str, int, int, int, dict[str, Any]]]:
    """Every independent size to time (its inputs are seeded: no shared data)."""
    return [(*s, conf) for s in sizes(conf)]


def write_outputs(conf: dict[str, Any], per_size: list[list[dict[str, Any]]], base: list[dict[str, Any]],
                  out_dir: Path) -> list[dict[str, Any]]:
    """The reduce: timings -> ``speed.csv/.json/.md/.png`` and ``table2.md`` in ``out_dir``; returns the rows."""
    rows = [r for rs in per_size for r in rs]
    t2 = table2_rows(rows, base)
    out_dir = Path(out_dir)
    write_results(out_dir, "speed", rows, conf, {"baselines": base, "table2": t2,
                                                 "note": "times in seconds; not reproducible byte for byte"})
    table = markdown_table(rows, COLUMNS)
    t2_md = markdown_table(t2) if t2 else ""
    base_md = markdown_table(base) if base else ""
    write_text_atomic(out_dir / "table2.md", t2_md + "\n" + base_md)
    write_text_atomic(out_dir / "speed.md", table)
    plot(rows, conf, out_dir / "speed.png")
    print(table)
    print("Table II, ours next to the paper's (seconds; ratio = ours / paper):\n")
    print(t2_md)
    print(base_md)
    return rows


#: timings contend for the cores: one size at a time unless asked
DEFAULT_WORKERS = 1


def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = 1, progress: bool = True,
         executor: Executor | None = None, cache_dir: Path | None = None) -> list[dict[str, Any]]:
    """Time every size of ``conf``; write ``speed.csv/.json/.png`` and ``table2.md`` to ``out_dir``.

    Timings are measurements of this run, not results to keep: no task cache (``cache_dir``
    is accepted for the shared front end and unused)."""
    conf = check_conf(conf)
    per_size = run_parallel(run_task, make_tasks(conf), workers=workers or 1, desc="speed", progress=progress,
                            executor=executor)
    base = time_baselines(conf) if conf["baselines"] else []
    return write_outputs(conf, per_size, base, out_dir)


# --------------------------------------------------------------------------- the report's section

#: the paper's Table II as the report quotes it
PAPER_TABLE_II_TEXT = ("Image matching without the max flow: 0.37 s (1 reference, 400 images), 0.64 s (2, 600); with "
                       "the max flow 0.67 s and 1.38 s; SeqSLAM 0.09 s, ABLE-M 0.01 s at (1, 400); 2.7 GHz Core i7.")


def section(d: dict[str, Any] | None, out_dir: Path) -> str:
    """This experiment's section of RESULTS.md from its JSON output ``d`` (None: not run yet)."""
    if not d:
        return "## 5. Speed\n\n(no results: run `scripts/experiment_speed.py`)\n"
    out = ["## 5. Speed (Table II)", ""]
    out.append(f"**The paper.** {PAPER_TABLE_II_TEXT} Ours: synthetic descriptors of HOG's length at 320x180, "
               "stages timed separately, best of the configured repeats, one size at a time (times are this "
               "machine's, shared by other jobs, so they move by tens of percent between runs).")
    out.append("")
    out.append(fig("speed/speed.png", "stage times against N, m and k_max"))
    if d.get("table2"):
        out.append("**Table II, ours next to the paper's** (seconds; `ours / paper` compares the totals with the "
                   "max flow):")
        out.append("")
        out.append(markdown_table(d["table2"], ("N", "m", "k_max", "solver", "matching (ours)", "matching (paper)",
                                                "with max flow (ours)", "with max flow (paper)", "ours / paper",
                                                "seqslam (ours)", "seqslam (paper)", "ablem (ours)", "ablem (paper)")))
    cols = ("experiment", "N", "m", "k_max", "nodes", "solver", "cost_s", "build_s", "solve_s", "surface_s",
            "total_s")
    out.append(markdown_table(d["rows"], cols))
    return "\n".join(out)
