#!/usr/bin/env python
"""The desynchronised suite: the default against every hand-set setting, nearest neighbour and DAG.

Re-timed Gardens Point walks (double speed, half speed, stop-and-go, variable speed, an
offset: truth exact) and the generated desynchronised presets (iiith-like, stlucia-like).
Writes ``desync.md``, ``desync.json``, ``desync.csv`` and ``desync.png`` into ``--out``
(default docs/results/desync) and prints the table. Also the synchronised rows: the
walks as recorded, where the trivial ``diagonal`` (frame j = frame j) is the answer.

    python scripts/desync_suite.py [--out DIR] [--no-generated] [--workers N | --scheduler ADDRESS|local]
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aligner.atomic import write_json_atomic, write_text_atomic  # noqa: E402
from aligner.baselines import diagonal, random_window  # noqa: E402
from aligner.metrics import GroundTruth  # noqa: E402
from placeenv import desync_suite as ds  # noqa: E402
from placematch_io import execution  # noqa: E402

GARDENS_POINT = ROOT.parent / "shared" / "data" / "gardens_point_walking"

SECTION_INTRO = """## 7. The tuning-free default on desynchronised runs (issue 9)

Written by `scripts/desync_suite.py` (outputs in `docs/results/desync/`). Synchronised
data cannot show matching ability (the flat surface k = 0 is its answer: see the last
table, where the trivial `diagonal` scores 1.000), so the suite re-times the real
Gardens Point test walks (double speed, half speed, stop-and-go with repeated and
skipped stretches, variable speed 0.5-2x, an offset of a sixth of the route; truth exact,
+-2 frames) and adds the generated desynchronised presets (iiith-like stop-and-go,
stlucia-like varying speeds; truth in metres, 6 m). Rows: `default` = `aligner.align()`
with no tuning argument (formulation `velocity`: coarse pass over the whole reference,
band, row and column normalised costs, the prior on the matched frame's advance relative
to the run's velocity (a probe chain's median slope, then the coarse path's slope per
stretch), eta by the evidence on the coarse pass (a slow run's frames weighted by its velocity) and by held-out prediction on the fine
one, references solved exactly and fused on each chain's normalised cost over 17 frames); `best of grid` = the best of 24 hand-set (formulation, eta, k_max)
settings for that case (8 velocity, 8 paper-graph, 8 exact-graph), picked in hindsight;
`nearest_band` = single-frame nearest neighbour inside the default's own band, on the
same normalised costs (what the sequence prior adds); `dag` = Naseer et al.'s DAG
shortest path over the whole reference (advance 0..4, hidden no-match nodes). The
paper's settings are their own rows (`paper eta=0.01 k=5`).
"""

def findings(rows: dict[str, dict[str, float]], summary: dict[str, dict], grid_means: dict[str, float]) -> str:
    """The section's findings, each computed from the numbers it states."""
    paper_best = {n: max(v for k, v in r.items() if k.startswith(("paper", "exact"))) for n, r in rows.items()}
    fast = [n for n in rows if n.endswith(("double_speed", "offset"))]
    below_nn = [n for n, r in rows.items() if r["default"] < r["nearest_band"]]
    below_dag = [n for n, r in rows.items() if r["default"] <= r["dag"]]
    misses = {n: s for n, s in summary.items() if s["gap"] < -0.03}
    best_fixed = max(grid_means, key=grid_means.get)
    mean_default = float(np.mean([r["default"] for r in rows.values()]))
    out = [
        "Findings: the paper's fixed window around the diagonal cannot follow a run at another speed "
        f"(double speed, offset: {min(paper_best[n] for n in fast):.2f}-{max(paper_best[n] for n in fast):.2f} "
        "for the best of its 16 settings), while the default finds the alignment with no parameter set; "
        + ("it is never below nearest neighbour in its band" if not below_nn else
           f"it is below nearest neighbour in its band on {', '.join(below_nn)}")
        + (" and above the DAG baseline on every case. " if not below_dag else
           f"; not above the DAG baseline on {', '.join(below_dag)}. ")
        + f"Its mean, {mean_default:.3f}, is {'above' if mean_default > grid_means[best_fixed] else 'not above'} "
        f"the best single setting chosen in hindsight on this very suite ({best_fixed}, "
        f"{grid_means[best_fixed]:.3f}).",
    ]
    if misses:
        out.append("Per case it trails the best of the 24 by more than 3 points on "
                   + "; ".join(f"{n} ({s['default']:.3f} against {s['best_grid']:.3f}, {s['best_setting']})"
                               for n, s in misses.items())
                   + ": eta=\"auto\" is good, not an oracle.")
    else:
        out.append("It is within 3 points of the best of the 24 settings on every case.")
    out.append("The criteria (the evidence on the coarse pass, held-out prediction on the fine pass, the "
               "sequence score of the pick, the probe of the velocity) were chosen on the re-timed Gardens "
               "Point walks; the generated presets are held-out checks.")
    return " ".join(out) + "\n"




def synchronised_rows(descs: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """The walks as recorded (frame j = frame j): the default, the paper, and the floors."""
    rows = {}
    for test, refs in ds.GARDENS_POINT_PAIRS:
        t, rs = descs[test], [descs[r] for r in refs]
        gt = GroundTruth.identity(len(t), len(rs), ds.GP_TOLERANCE)
        case = ds.Case(f"gp:{test}:synchronised", t, tuple(rs), gt)
        row = ds.run_case(case)
        row["diagonal"] = ds.accuracy(diagonal.match(len(t), [len(r) for r in rs]), gt)
        row["random (±5)"] = ds.accuracy(random_window.match(len(t), [len(r) for r in rs], {"k_max": 5}), gt)
        rows[case.name] = row
    return rows


def table(rows: dict[str, dict[str, float]], columns: list[str]) -> str:
    out = ["| case | " + " | ".join(columns) + " |", "|---|" + "---|" * len(columns)]
    for name, r in rows.items():
        out.append(f"| {name} | " + " | ".join(f"{r[c]:.3f}" if c in r else "" for c in columns) + " |")
    return "\n".join(out)


def plot(rows: dict[str, dict[str, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aligner.atomic import atomic_path

    names = list(rows)
    x = np.arange(len(names))
    series = [("default", "C0"), ("best of grid", "C2"), ("paper eta=0.01 k=5", "C3"), ("nearest_band", "C1"), ("dag", "C4")]
    fig, ax = plt.subplots(figsize=(12, 4.5), dpi=100)
    w = 0.16
    for i, (key, colour) in enumerate(series):
        vals = [rows[n].get(key, np.nan) for n in names]
        ax.bar(x + (i - 2) * w, vals, w, label=key.replace("nearest_band", "nearest in the band"), color=colour)
    ax.set_xticks(x, [n.replace("gp:", "").replace("gen:", "") for n in names], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("share within tolerance")
    ax.set_ylim(0, 1.22)
    ax.legend(fontsize=8, ncol=5, loc="upper center", frameon=False)
    ax.set_title("desynchronised suite: the default (no tuning) against 24 hand-set settings and the baselines")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "desync")
    ap.add_argument("--no-generated", action="store_true", help="Gardens Point only (no rendering)")
    execution.add_arguments(ap, what="the cases")
    args = ap.parse_args()
    try:
        executor = execution.Executor.from_args(args)
    except execution.ExecutionError as e:
        ap.error(str(e))
    descs = ds.gardens_point_descriptors(GARDENS_POINT)
    cases = ds.gardens_point_cases(descs) + ([] if args.no_generated else ds.generated_cases(progress=True))
    with executor:  # one task per case (its descriptors travel with it)
        rows = dict(zip([c.name for c in cases], executor.map(ds.run_case, cases, desc="cases", unit="case")))
    summary = ds.summarise(rows)
    for name, s in summary.items():
        rows[name]["best of grid"] = s["best_grid"]
    grid_means = {f"{f} eta={e} k={k}": float(np.mean([r[f"{f} eta={e} k={k}"] for n, r in rows.items()]))
                  for f, e, k in ds.GRID}
    means = {"default": float(np.mean([r["default"] for r in rows.values()])),
             "nearest_band": float(np.mean([r["nearest_band"] for r in rows.values()])),
             "dag": float(np.mean([r["dag"] for r in rows.values()]))}
    within = sum(s["gap"] >= -0.03 for s in summary.values())
    sync = synchronised_rows(descs)
    args.out.mkdir(parents=True, exist_ok=True)
    cols = ["default", "best of grid", "nearest_band", "dag", "velocity eta=1.0 k=auto", "paper eta=0.01 k=5",
            "paper eta=0.3 k=20", "exact eta=0.3 k=20"]
    best_fixed = max(grid_means, key=grid_means.get)
    md = [
        "## Desynchronised suite (share of test frames matched within tolerance)\n",
        table(rows, cols), "",
        f"Means over the {len(rows)} cases: default {means['default']:.3f}, nearest in the default's band "
        f"{means['nearest_band']:.3f}, DAG {means['dag']:.3f}; best single hand-set setting in hindsight "
        f"({best_fixed}) {grid_means[best_fixed]:.3f}; best paper-graph setting "
        f"{max(v for k, v in grid_means.items() if k.startswith('paper')):.3f}. The default is within 3 points of "
        f"the best of the {len(ds.GRID)} settings on {within} of {len(rows)} cases.\n",
        "## Synchronised walks (frame j = frame j: the diagonal is the answer)\n",
        table(sync, ["default", "diagonal", "random (±5)", "nearest_band", "dag", "paper eta=0.01 k=5", "paper eta=0.3 k=20"]),
        "",
    ]
    text = "\n".join(md)
    write_text_atomic(args.out / "desync.md", text)
    write_text_atomic(args.out / "section.md", SECTION_INTRO + "\n" + text.replace("## ", "### ")
                      + "\n" + findings(rows, summary, grid_means))
    write_json_atomic(args.out / "desync.json", {"rows": rows, "synchronised": sync, "summary": summary,
                                                 "grid_means": grid_means, "means": means, "grid": [list(g) for g in ds.GRID]})
    buf = io.StringIO()
    keys = sorted({k for r in rows.values() for k in r})
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["case", *keys])
    for n, r in rows.items():
        w.writerow([n, *(f"{r[k]:.6f}" for k in keys)])
    write_text_atomic(args.out / "desync.csv", buf.getvalue())
    plot(rows, args.out / "desync.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
