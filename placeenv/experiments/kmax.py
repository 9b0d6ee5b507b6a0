"""Experiment 1: the window half-width k_max on synchronised and on desynchronised runs.

The paper (V-B, Table I, Fig. 6b): on IIIT-H, whose runs are out of sync, a larger k_max
lowers the localisation error (40 -> 70 -> 100); on Nordland, whose runs are in sync, a
*smaller* k_max raises precision at 100 % recall (~10 % and ~22 % for two decrements).

Here the same sweep runs on generated scenarios where the sync is known exactly: for every
scenario the true drift (``max |true frame - j|``) and the covering k_max (the smallest
window holding a correct frame for every query) come from the ground truth, and every row
carries the window's *coverage* (the share of queries that can be right at all). Single-
frame nearest neighbour inside the same window is run beside the aligner, so the gap
between the two is what the flow network adds at each k_max; ``maxflow-independent`` (one
network per reference, no edges between references) shows what the edges that tie the
same shift k across references do when the references are not in sync with each other.

Writes ``kmax.csv/.json`` (one row per scenario x method x k_max), ``kmax.png`` (P@100R and
AUC against k_max), ``kmax_pr.png`` (Fig. 6b: the paper's PR curves for a few k_max),
``table1.md`` (Table I's figures, thresholds scaled to the route) and ``kmax.md``.

    .venv/bin/python scripts/ablate_kmax.py --conf quick --out /tmp/kmax
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from placeenv.experiments.tables import fig, fmt, pick
from placematch_io.execution import Executor

from placeenv.experiments import (
    ExperimentError,
    check_entries,
    covering_k_max,
    describe_setup,
    evaluate,
    markdown_table,
    paper_pr_curve,
    prepare_setups,
    run_baseline,
    run_maxflow,
    run_maxflow_independent,
    run_parallel,
    task_cache,
    save_figure,
    scaled_thresholds,
    scenarios,
    shared,
    window_coverage,
    write_results,
    write_text_atomic,
)

confs: dict[str, dict[str, Any]] = {
    # test / CI scale (placeenv.experiments.SCENARIOS["quick"]: 96x72, 200-300 m; seconds)
    "quick": {
        "scenarios": scenarios("quick", "nordland-like", "iiith-like"),
        "feature": "hog",
        "tolerance_m": 6.0,  # default; every scenario sets its own
        "k_max": [1, 2, 5, 10, 20, 40, 80],
        "add_covering": True,  # also run each scenario's covering k_max + 2
        "eta": 0.01,
        "formulation": "paper",
        "baselines": ["nearest"],
        "independent": True,
        "pr_k_max": [2, 10, 40],
    },
    # the report (SCENARIOS["report"]: the presets at full length, 128x96)
    "report": {
        "scenarios": scenarios("report", "nordland-like", "iiith-like", "stlucia-like"),
        "feature": "hog",
        "tolerance_m": 6.0,
        "k_max": [1, 2, 3, 5, 10, 20, 40, 70, 100, 150],
        "add_covering": True,
        "eta": 0.01,
        "formulation": "paper",
        "baselines": ["nearest"],
        "independent": True,
        "pr_k_max": [2, 10, 40, 100],
    },
}

#: frames added to the covering k_max, so the window is not tight at its edge
COVER_MARGIN = 2


def check_conf(conf: dict[str, Any]) -> dict[str, Any]:
    need = {"scenarios", "feature", "tolerance_m", "k_max", "add_covering", "eta", "formulation", "baselines",
            "independent", "pr_k_max"}
    missing = need - set(conf)
    if missing:
        raise ExperimentError(f"kmax conf: missing key(s) {sorted(missing)}")
    ks = conf["k_max"]
    if not ks or any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in ks):
        raise ExperimentError(f"kmax conf: k_max must be a list of integers >= 1, got {ks!r}")
    bad = [b for b in conf["baselines"] if b not in ("nearest", "seqslam", "ablem", "random")]
    if bad:
        raise ExperimentError(f"kmax conf: unknown baseline(s) {bad}")
    check_entries(conf["scenarios"], conf["tolerance_m"])
    return conf


def run_task(task: tuple[str, str, int, dict[str, Any]]) -> dict[str, Any]:
    """One task, scenario x method x k_max -> a row and the paper's PR curve (reads :func:`shared`)."""
    name, method, k, conf = task
    setup = shared()["setups"][name]
    if method == "maxflow":
        m = run_maxflow(setup, k_max=k, eta=conf["eta"], formulation=conf["formulation"])
        extra = {"double_cut_columns": m.double_cut_columns}
    elif method == "maxflow-independent":
        m = run_maxflow_independent(setup, k_max=k, eta=conf["eta"], formulation=conf["formulation"])
        extra = {}
    else:
        m = run_baseline(setup, method, {"k_max": k})
        extra = {}
    row = {"scenario": name, "method": method, "k_max": k, "coverage": window_coverage(setup.gt, k),
           **evaluate(m, setup.gt, error_thresholds_m=shared()["thresholds"][name]), **extra}
    p, r = paper_pr_curve(m, setup.gt)
    return {"row": row, "curve": (p, r)}


def scenario_k_max(conf: dict[str, Any], setup) -> list[int]:
    """The k_max values run on one scenario (the conf's, plus its covering k_max + margin)."""
    ks = set(conf["k_max"])
    if conf["add_covering"]:
        ks.add(covering_k_max(setup.gt) + COVER_MARGIN)
    return sorted(ks)


def prepare(conf: dict[str, Any], *, workers: int | None, progress: bool) -> dict[str, Any]:
    """The data every task reads: the setups (rendered and described) and their thresholds."""
    setups = prepare_setups(conf["scenarios"], feature=conf["feature"], tolerance_m=conf["tolerance_m"],
                            workers=workers, progress=progress)
    return {"setups": setups, "thresholds": {n: scaled_thresholds(s) for n, s in setups.items()}}


def make_tasks(conf: dict[str, Any], data: dict[str, Any]) -> list[tuple[str, str, int, dict[str, Any]]]:
    """Every independent (scenario, method, k_max) of the sweep, in the rows' order."""
    methods = ["maxflow", *conf["baselines"]]
    return [(n, meth, k, conf) for n, s in data["setups"].items()
            for meth in methods + (["maxflow-independent"] if conf["independent"] and s.num_references > 1 else [])
            for k in scenario_k_max(conf, s)]


def plot_sweep(rows: list[dict[str, Any]], facts: dict[str, dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(facts)
    fig, axes = plt.subplots(1, len(names), figsize=(4.2 * len(names), 3.4), squeeze=False)
    for ax, name in zip(axes[0], names):
        for method, ls in (("maxflow", "-"), ("nearest", "--"), ("seqslam", "-."), ("ablem", ":")):
            if method == "maxflow":
                ind = sorted((r for r in rows if r["scenario"] == name and r["method"] == "maxflow-independent"),
                             key=lambda r: r["k_max"])
                if ind:
                    ax.plot([r["k_max"] for r in ind], [r["p100r_paper"] for r in ind], "-^", ms=3, color="tab:orange",
                            label="P@100R maxflow, no edges between references")
            sel = sorted((r for r in rows if r["scenario"] == name and r["method"] == method), key=lambda r: r["k_max"])
            if not sel:
                continue
            ks = [r["k_max"] for r in sel]
            ax.plot(ks, [r["p100r_paper"] for r in sel], ls, marker="o", ms=3, color="tab:red", label=f"P@100R {method}")
            ax.plot(ks, [r["auc"] for r in sel], ls, marker="s", ms=3, color="tab:blue", label=f"AUC {method}")
        sel = sorted((r for r in rows if r["scenario"] == name and r["method"] == "maxflow"), key=lambda r: r["k_max"])
        ax.plot([r["k_max"] for r in sel], [r["coverage"] for r in sel], ":", color="gray", label="window coverage")
        ax.axvline(max(facts[name]["covering_k_max"], 0.8), color="k", lw=0.8, ls=":")
        ax.set_xscale("log")
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("k_max (frames)")
        ax.set_title(f"{name}: drift {facts[name]['true_drift_frames']}, covering k_max {facts[name]['covering_k_max']}",
                     fontsize=8)
        ax.grid(alpha=0.3)
    h, lab = axes[0][0].get_legend_handles_labels()
    seen = {}
    for a in axes[0]:
        for hh, ll in zip(*a.get_legend_handles_labels()):
            seen.setdefault(ll, hh)
    h, lab = list(seen.values()), list(seen)
    fig.legend(h, lab, loc="lower center", ncol=4, fontsize=7, frameon=False, bbox_to_anchor=(0.5, -0.14))
    fig.tight_layout()
    return save_figure(fig, path, dpi=72)


def plot_pr(results: list[dict[str, Any]], conf: dict[str, Any], names: list[str], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.2), squeeze=False)
    cmap = plt.get_cmap("viridis")
    ks = [k for k in conf["pr_k_max"] if k in conf["k_max"]]
    for ax, name in zip(axes[0], names):
        for c, k in enumerate(ks):
            for res in results:
                r = res["row"]
                if r["scenario"] == name and r["method"] == "maxflow" and r["k_max"] == k:
                    p, rec = res["curve"]
                    ax.plot(rec, p, color=cmap(c / max(1, len(ks) - 1)),
                            label=f"k_max={k} (P@100R {r['p100r_paper']:.2f})")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall (paper: FN = rejected)")
        ax.set_ylabel("precision")
        ax.set_title(name, fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
        ax.grid(alpha=0.3)
    fig.suptitle("max-flow PR curves for several k_max (the paper's Fig. 6b)", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=72)


COLUMNS = ("scenario", "method", "k_max", "coverage", "auc", "auc_paper", "p100r_paper", "p100r", "r100p", "r1",
           "mean_err_m", "var_err_m2", "pct_gt_T1", "pct_gt_T2", "pct_gt_T3", "double_cut_columns")


def table1(rows: list[dict[str, Any]], facts: dict[str, dict], thresholds: dict[str, tuple]) -> str:
    """Table I's layout: per scenario and k_max, the mean error, variance and % beyond T1/T2/T3."""
    out = []
    for name in facts:
        t = thresholds[name]
        sel = [r for r in rows if r["scenario"] == name and r["method"] == "maxflow"]
        out.append(f"**{name}** (thresholds {t[0]:g} / {t[1]:g} / {t[2]:g} m = the paper's 7 / 10 / 15 m scaled "
                   f"by {facts[name]['metres_per_frame']:.2f} m per frame)\n")
        out.append(markdown_table(sel, ("k_max", "coverage", "mean_err_m", "var_err_m2", "pct_gt_T1", "pct_gt_T2",
                                        "pct_gt_T3"),
                                  {"mean_err_m": "mean error (m)", "var_err_m2": "variance (m^2)",
                                   "pct_gt_T1": f"% > {t[0]:g} m", "pct_gt_T2": f"% > {t[1]:g} m",
                                   "pct_gt_T3": f"% > {t[2]:g} m"}, digits=2))
    return "\n".join(out)


def write_outputs(conf: dict[str, Any], data: dict[str, Any], results: list[dict[str, Any]],
                  out_dir: Path) -> list[dict[str, Any]]:
    """The reduce: the tasks' results -> CSV/JSON/PNG/Markdown in ``out_dir``; returns the rows."""
    setups = data["setups"]
    rows = [r["row"] for r in results]
    facts = {n: describe_setup(s) for n, s in setups.items()}
    thresholds = data["thresholds"]
    out_dir = Path(out_dir)
    write_results(out_dir, "kmax", rows, conf, {"scenarios": facts, "thresholds_m": thresholds})
    md = markdown_table(rows, COLUMNS)
    write_text_atomic(out_dir / "kmax.md", md)
    write_text_atomic(out_dir / "table1.md", table1(rows, facts, thresholds))
    plot_sweep(rows, facts, out_dir / "kmax.png")
    plot_pr(results, conf, list(setups), out_dir / "kmax_pr.png")
    print(md)
    return rows


def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True,
         executor: Executor | None = None, cache_dir: Path | None = None) -> list[dict[str, Any]]:
    """Run the k_max sweep of ``conf``; write the CSV/JSON/PNG/Markdown to ``out_dir``; return the rows."""
    conf = check_conf(conf)
    data = prepare(conf, workers=workers, progress=progress)
    results = run_parallel(run_task, make_tasks(conf, data), workers=workers, shared_data=data, desc="k_max",
                           progress=progress, executor=executor,
                           cache=task_cache(out_dir, conf, cache_dir))
    return write_outputs(conf, data, results, out_dir)


# --------------------------------------------------------------------------- the report's section

#: the paper's numbers (V-B) the report sets beside ours: Table I (IIIT-H, 3 references, test run 4,
#: 1000 frames at 10 fps) and Fig. 6b
PAPER_TABLE_I = [
    {"k_max": 40, "mean_err_m": 9.4858, "var": 23.1984, "pct7": 63.8, "pct10": 39.7, "pct15": 11.7},
    {"k_max": 70, "mean_err_m": 8.6064, "var": 17.2743, "pct7": 57.7, "pct10": 34.1, "pct15": 5.6},
    {"k_max": 100, "mean_err_m": 7.8319, "var": 13.2422, "pct7": 56.4, "pct10": 26.8, "pct15": 1.7},
]
PAPER_FIG6B = ("Nordland (synchronised, two seasons, +-1 image): P@100R rises by ~10 % and ~22 % for the first and "
               "second decrement of k_max (the values are not given in the text).")


def section(d: dict[str, Any] | None, out_dir: Path) -> str:
    """This experiment's section of RESULTS.md from its JSON output ``d`` (None: not run yet)."""
    if not d:
        return "## 1. k_max\n\n(no results: run `scripts/ablate_kmax.py`)\n"
    rows, facts = d["rows"], d["scenarios"]
    out = ["## 1. k_max on synchronised and desynchronised runs (Table I, Fig. 6b)", ""]
    out.append(f"**The paper.** {PAPER_FIG6B} IIIT-H (desynchronised, Table I): larger k_max lowers the error "
               "(below). Here: max-flow (eta = 0.01, paper graph) and single-frame nearest neighbour in the same "
               "window, every k_max, every scenario; `coverage` is the share of queries with a correct frame "
               "inside the window in some reference; `independent` is max-flow with one network per reference "
               "(no edges between references); `oracle` the share of queries whose local match is right in some "
               "reference (a perfect global pick).")
    out.append("")
    out.append(fig("kmax/kmax.png", "P@100R and AUC against k_max"))
    out.append(fig("kmax/kmax_pr.png", "PR curves for several k_max"))
    table = []
    for name in facts:
        for k in sorted({r["k_max"] for r in pick(rows, scenario=name)}):
            mf = pick(rows, scenario=name, method="maxflow", k_max=k)
            nn = pick(rows, scenario=name, method="nearest", k_max=k)
            ind = pick(rows, scenario=name, method="maxflow-independent", k_max=k)
            if not mf:
                continue
            table.append({"scenario": name, "k_max": k, "coverage": mf[0]["coverage"],
                          "max-flow P@100R": mf[0]["p100r_paper"], "max-flow AUC": mf[0]["auc"],
                          "independent P@100R": ind[0]["p100r_paper"] if ind else None,
                          "nearest P@100R": nn[0]["p100r_paper"] if nn else None,
                          "oracle": mf[0].get("local_oracle"),
                          "independent oracle": ind[0].get("local_oracle") if ind else None,
                          "max-flow mean error (m)": mf[0]["mean_err_m"]})
    out.append(markdown_table(table))
    out.append("**Table I, ours** (max-flow; thresholds scaled from the paper's 7 / 10 / 15 m at ~1 m per frame "
               "to our frame spacing, see `scaled_thresholds`):")
    out.append("")
    t1 = out_dir / "results" / "kmax" / "table1.md"
    if t1.is_file():
        out.append(t1.read_text())
    out.append("**Table I, the paper** (IIIT-H):")
    out.append("")
    out.append(markdown_table(PAPER_TABLE_I, headers={"mean_err_m": "mean error (m)", "var": "variance",
                                                        "pct7": "% > 7 m", "pct10": "% > 10 m", "pct15": "% > 15 m"},
                              digits=2))
    return "\n".join(out)


def findings(d: dict[str, Any] | None) -> list[str]:
    """The measured findings of ``d`` for RESULTS.md, each sentence computed from the numbers it states."""
    if not d:
        return []
    rows, facts = d["rows"], d["scenarios"]
    out = []
    for name, f in facts.items():
        mf = sorted(pick(rows, scenario=name, method="maxflow"), key=lambda r: r["k_max"])
        if not mf:
            continue
        ks = [r["k_max"] for r in mf]
        p = [r["p100r_paper"] for r in mf]
        best = ks[int(np.argmax(p))]
        sync = f["true_drift_frames"] <= 1
        if sync:
            mono = all(a >= b - 1e-12 for a, b in zip(p, p[1:]))
            steps = ", ".join(f"k_max {ks[i + 1]} -> {ks[i]}: {100 * (p[i] - p[i + 1]):+.1f} points"
                              for i in range(min(3, len(ks) - 1)))
            verdict = ("The paper's direction holds: a wider window only adds distractors when the true match is "
                       "at k = 0." if mono and p[0] > p[-1] else
                       f"The paper's direction holds only on the whole (best at k_max {best})." if p[0] >= p[-1]
                       else "The paper's direction does not hold here.")
            out.append(f"**{name} (synchronised)**: P@100R is {'non-increasing' if mono else 'not monotone'} in "
                       f"k_max ({fmt(p[0])} at k_max {ks[0]}, {fmt(p[-1])} at {ks[-1]}); the first "
                       f"decrements: {steps}. {verdict}")
        else:
            partial = [r for r in mf if r["coverage"] < 1 - 1e-12]
            full = [r for r in mf if r["coverage"] >= 1 - 1e-12]
            pp = [r["p100r_paper"] for r in partial]
            rising = all(b >= a for a, b in zip(pp, pp[1:]))
            err = [r["mean_err_m"] for r in mf]
            txt = (f"**{name} (desynchronised, drift {f['true_drift_frames']} frames)**: P@100R {fmt(p[0])} at k_max "
                   f"{ks[0]}, best {fmt(max(p))} at k_max {best}, {fmt(p[-1])} at {ks[-1]}; mean error "
                   f"{fmt(err[0], 1)} m at k_max {ks[0]}, lowest {fmt(min(err), 1)} m.")
            if partial:
                txt += (f" While the window misses correct frames (coverage < 1, up to k_max {partial[-1]['k_max']}) "
                        f"P@100R {'rises with every step' if rising else 'does not rise steadily'} "
                        f"({fmt(pp[0])} -> {fmt(pp[-1])}): the paper's IIIT-H trend "
                        f"{'holds' if rising else 'does not hold'}.")
            if full and max(r["p100r_paper"] for r in full) - full[-1]["p100r_paper"] > 0.005:
                top = max(full, key=lambda r: r["p100r_paper"])
                txt += (f" Past full coverage a wider window only adds distractors: {fmt(top['p100r_paper'])} at "
                        f"k_max {top['k_max']} -> {fmt(full[-1]['p100r_paper'])} at {full[-1]['k_max']}.")
            ind = sorted(pick(rows, scenario=name, method="maxflow-independent"), key=lambda r: r["k_max"])
            if ind:
                bi = max(ind, key=lambda r: r["p100r_paper"])
                txt += (f" Without the edges between references: best {fmt(bi['p100r_paper'])} at k_max "
                        f"{bi['k_max']}, {fmt(ind[-1]['p100r_paper'])} at {ind[-1]['k_max']} (joint network "
                        f"{fmt(p[-1])}).")
                txt += coupling_locus(mf[-1], ind[-1])
            out.append(txt)
    return out


def coupling_locus(joint: dict[str, Any], independent: dict[str, Any]) -> str:
    """Where the edges between references lose: in the local matches (oracle) or in the global pick."""
    oj, oi = joint.get("local_oracle"), independent.get("local_oracle")
    if oj is None or oi is None:
        return ""
    dp = independent["p100r_paper"] - joint["p100r_paper"]
    do = oi - oj
    where = ("in the global pick: the local matches are about as often right in some reference"
             if abs(do) < 0.5 * abs(dp) else "in the local matches: fewer queries have a right match in some reference")
    return (f" At k_max {joint['k_max']} the oracle (right in some reference) is {fmt(oj)} joint against "
            f"{fmt(oi)} independent, P@100R {fmt(joint['p100r_paper'])} against {fmt(independent['p100r_paper'])}: "
            f"the difference is {where}.")
