"""Experiment 3: the number of reference runs, 1..N (the paper's Fig. 7b).

The paper (V-C, St Lucia, k_max = 50, TP within 15 m): test run A against B, then B + C,
then B..F; "the improvement in precision is approximately 15 % at 100 % recall" from one
reference to two, and adding D, E, F improves it further "but not as much".

Here one test run is aligned to the first n references of the scenario (the paper's
protocol, ``order`` = in order) and, so that the answer does not hang on one ordering, to
*every* subset of n references (``subsets``: mean, min and max over them). k_max is fixed
per scenario (``"covering"`` = the ground truth's covering k_max + 2, or a number).

The paper's network ties the references together in one order (the occlusion edges
(i, j, k) -> (i+1, j, k) run one way), so the joint result depends on that order:
``orders`` also aligns the test to the full set of references in *every other order*
(``permutation`` rows; N! - 1 of them, at most 119 for 5 references), and the summary
gives the spread (``orders``, ``p100r_orders_min/mean/max``) beside the uncoupled
``independent`` number, which no order changes.

Two diagnostics come with every multi-reference row: ``independent`` -- the same
subset with one network per reference (no edges between references, which tie the same
shift k across them; the global pick unchanged), and ``local_oracle`` -- the share of
queries whose local match is right in *some* reference (what a perfect pick would give).

Writes ``references.csv/.json`` (one row per subset or order), ``references.md`` (the summary per n),
``references.png`` (P@100R and AUC against n; the in-order PR curves, Fig. 7b).

    .venv/bin/python scripts/ablate_references.py --conf quick --out /tmp/refs
"""
from __future__ import annotations

import itertools
from pathlib import Path
from typing import Any

import numpy as np

from placeenv.experiments.tables import fig, fmt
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
    run_maxflow,
    run_maxflow_independent,
    run_parallel,
    task_cache,
    save_figure,
    scaled_thresholds,
    scenarios,
    shared,
    write_results,
    write_text_atomic,
)

#: frames added to the covering k_max, so the window is not tight at its edge
COVER_MARGIN = 2

confs: dict[str, dict[str, Any]] = {
    "quick": {
        "scenarios": scenarios("quick", "iiith-like-4refs"),
        "feature": "hog",
        "tolerance_m": 6.0,  # default; every scenario sets its own
        "k_max": "covering",
        "eta": 0.01,
        "formulation": "paper",
        "max_references": 5,
        "subsets": True,
        "orders": True,
    },
    "report": {
        # every scenario: the trend with n is not the same on all of them
        "scenarios": scenarios("report", "iiith-like", "nordland-like", "stlucia-like"),
        "feature": "hog",
        "tolerance_m": 6.0,  # default; every scenario sets its own
        "k_max": "covering",
        "eta": 0.01,
        "formulation": "paper",
        "max_references": 5,
        "subsets": True,
        "orders": True,
    },
}


def check_conf(conf: dict[str, Any]) -> dict[str, Any]:
    need = {"scenarios", "feature", "tolerance_m", "k_max", "eta", "formulation", "max_references", "subsets"}
    missing = need - set(conf)
    if missing:
        raise ExperimentError(f"references conf: missing key(s) {sorted(missing)}")
    k = conf["k_max"]
    if k != "covering" and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
        raise ExperimentError(f"references conf: k_max must be 'covering' or an integer >= 1, got {k!r}")
    n = conf["max_references"]
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ExperimentError(f"references conf: max_references must be an integer >= 1, got {n!r}")
    if not isinstance(conf.setdefault("orders", False), bool):
        raise ExperimentError(f"references conf: orders must be true or false, got {conf['orders']!r}")
    check_entries(conf["scenarios"], conf["tolerance_m"])
    return conf


def reorderings(num: int) -> list[tuple[int, ...]]:
    """Every order of all ``num`` references except the given one (that is a subset row already)."""
    return [p for p in itertools.permutations(range(num)) if p != tuple(range(num))]


def subsets(num: int, limit: int, every: bool) -> list[tuple[int, ...]]:
    """Reference subsets to run: the first n for n = 1..limit, and (``every``) all the others."""
    limit = min(limit, num)
    out = [tuple(range(n)) for n in range(1, limit + 1)]
    if every:
        out += [c for n in range(1, limit + 1) for c in itertools.combinations(range(num), n) if c != tuple(range(n))]
    return out


def run_task(task: tuple[str, tuple[int, ...], dict[str, Any]]) -> dict[str, Any]:
    """One task, scenario x reference subset (or order) -> a row (and the PR curve of an in-order subset)."""
    name, refs, conf = task
    full = shared()["setups"][name]
    setup = full.subset(refs)
    opts = {"k_max": shared()["k_max"][name], "eta": conf["eta"], "formulation": conf["formulation"]}
    a = run_maxflow(setup, **opts)
    permutation = len(refs) == full.num_references and sorted(refs) != list(refs)
    row = {"scenario": name, "n": len(refs), "order": refs == tuple(range(len(refs))), "permutation": permutation,
           "references": "+".join(full.references[i] for i in refs),
           **evaluate(a, setup.gt, error_thresholds_m=shared()["thresholds"][name])}
    row.setdefault("local_oracle", row["p100r_paper"])
    if permutation:  # one network per reference: the order cannot matter, its subset row has the number
        row["p100r_independent"] = None
    else:
        ind = run_maxflow_independent(setup, **opts) if len(refs) > 1 else a
        row["p100r_independent"] = evaluate(ind, setup.gt)["p100r_paper"]
    # which reference the global best match came from, per reference: the "extra information"
    row["picked"] = "/".join(str(int((a.best_ref == i).sum())) for i in range(len(refs)))
    p, r = paper_pr_curve(a, setup.gt)
    return {"row": row, "curve": (p, r) if row["order"] else None}


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per scenario and n: the in-order row, mean/min/max over every subset of n references and,
    for all references, over every order of them."""
    out = []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        for n in sorted({r["n"] for r in rows if r["scenario"] == name}):
            every = [r for r in rows if r["scenario"] == name and r["n"] == n]
            sel = [r for r in every if not r.get("permutation")]
            first = next(r for r in sel if r["order"])
            orders = [first] + [r for r in every if r.get("permutation")]
            po = np.array([r["p100r_paper"] for r in orders])
            p = np.array([r["p100r_paper"] for r in sel])
            a = np.array([r["auc"] for r in sel])
            out.append({"scenario": name, "n": n, "references (in order)": first["references"],
                        "p100r_paper": first["p100r_paper"], "auc": first["auc"],
                        "p100r_independent": first["p100r_independent"], "local_oracle": first["local_oracle"],
                        "mean_err_m": first["mean_err_m"], "subsets": len(sel),
                        "p100r_mean": float(p.mean()), "p100r_min": float(p.min()), "p100r_max": float(p.max()),
                        "p100r_independent_mean": float(np.mean([r["p100r_independent"] for r in sel])),
                        "local_oracle_mean": float(np.mean([r["local_oracle"] for r in sel])),
                        "auc_mean": float(a.mean()),
                        "orders": len(orders), "p100r_orders_mean": float(po.mean()),
                        "p100r_orders_min": float(po.min()), "p100r_orders_max": float(po.max())})
    return out


def plot(results: list[dict[str, Any]], summary: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(s["scenario"] for s in summary))
    fig, axes = plt.subplots(len(names), 2, figsize=(8.4, 3.2 * len(names)), squeeze=False)
    for a, name in enumerate(names):
        ax = axes[a][0]
        sel = [s for s in summary if s["scenario"] == name]
        ns = [s["n"] for s in sel]
        ax.plot(ns, [s["p100r_paper"] for s in sel], "-o", color="tab:red", ms=4, label="P@100R, first n (paper)")
        ax.plot(ns, [s["auc"] for s in sel], "-s", color="tab:blue", ms=4, label="AUC, first n")
        if any(s["subsets"] > 1 for s in sel):
            ax.fill_between(ns, [s["p100r_min"] for s in sel], [s["p100r_max"] for s in sel], color="tab:red",
                            alpha=0.15, label="P@100R, min-max over subsets")
            ax.plot(ns, [s["p100r_mean"] for s in sel], ":", color="tab:red", label="P@100R, mean over subsets")
        ax.plot(ns, [s["p100r_independent"] for s in sel], "--^", color="tab:orange", ms=4,
                label="P@100R, first n, no edges between references")
        ax.plot(ns, [s["local_oracle"] for s in sel], "--", color="gray", label="right in some reference (oracle pick)")
        ax.set_xticks(ns)
        ax.set_xlabel("number of references")
        ax.set_ylim(0, 1.02)
        ax.set_title(f"{name}", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
        ax = axes[a][1]
        cmap = plt.get_cmap("viridis")
        curves = [res for res in results if res["row"]["scenario"] == name and res["curve"] is not None]
        for res in sorted(curves, key=lambda r: r["row"]["n"]):
            p, r = res["curve"]
            n = res["row"]["n"]
            ax.plot(r, p, color=cmap((n - 1) / max(1, len(curves) - 1)),
                    label=f"{n} ref{'s' if n > 1 else ''} (P@100R {res['row']['p100r_paper']:.2f})")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.02)
        ax.set_xlabel("recall (paper: FN = rejected)")
        ax.set_ylabel("precision")
        ax.set_title("PR curves, first n references (Fig. 7b)", fontsize=9)
        ax.legend(fontsize=7, loc="lower left")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return save_figure(fig, path, dpi=72)


COLUMNS = ("scenario", "n", "order", "permutation", "references", "auc", "p100r_paper", "p100r_independent",
           "local_oracle", "r1", "mean_err_m", "picked")


def prepare(conf: dict[str, Any], *, workers: int | None, progress: bool) -> dict[str, Any]:
    """The data every task reads: setups, their k_max, thresholds."""
    setups = prepare_setups(conf["scenarios"], feature=conf["feature"], tolerance_m=conf["tolerance_m"],
                            workers=workers, progress=progress)
    ks = {n: covering_k_max(s.gt) + COVER_MARGIN if conf["k_max"] == "covering" else int(conf["k_max"])
          for n, s in setups.items()}
    return {"setups": setups, "k_max": ks, "thresholds": {n: scaled_thresholds(s) for n, s in setups.items()}}


def make_tasks(conf: dict[str, Any], data: dict[str, Any]) -> list[tuple[str, tuple[int, ...], dict[str, Any]]]:
    """Every independent (scenario, reference subset), then (``orders``) every other order of all references."""
    return [(n, refs, conf) for n, s in data["setups"].items()
            for refs in subsets(s.num_references, conf["max_references"], conf["subsets"])
            + (reorderings(s.num_references) if conf["orders"] and s.num_references <= conf["max_references"] else [])]


def write_outputs(conf: dict[str, Any], data: dict[str, Any], results: list[dict[str, Any]],
                  out_dir: Path) -> list[dict[str, Any]]:
    """The reduce: rows and curves -> ``references.csv/.json/.md/.png`` in ``out_dir``; returns the rows."""
    rows = [r["row"] for r in results]
    summary = summarise(rows)
    out_dir = Path(out_dir)
    write_results(out_dir, "references", rows, conf, {"summary": summary, "k_max": data["k_max"],
                                                      "scenarios": {n: describe_setup(s)
                                                                    for n, s in data["setups"].items()}})
    md = markdown_table(summary)
    write_text_atomic(out_dir / "references.md", md + "\n" + markdown_table([r for r in rows if r["order"]], COLUMNS))
    plot(results, summary, out_dir / "references.png")
    print(md)
    return rows


def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True,
         executor: Executor | None = None, cache_dir: Path | None = None) -> list[dict[str, Any]]:
    """Run every reference subset of ``conf``; write the outputs to ``out_dir``; return the rows."""
    conf = check_conf(conf)
    data = prepare(conf, workers=workers, progress=progress)
    results = run_parallel(run_task, make_tasks(conf, data), workers=workers, shared_data=data, desc="references",
                           progress=progress, executor=executor,
                           cache=task_cache(out_dir, conf, cache_dir))
    return write_outputs(conf, data, results, out_dir)


# --------------------------------------------------------------------------- the report's section

#: the paper's claim (V-C) the report sets beside ours
PAPER_FIG7B = ("St Lucia (desynchronised, k_max = 50, TP within 15 m): P@100R +~15 % from one reference (B) to two "
               "(B + C); adding D, E, F improves it further, but less.")


def section(d: dict[str, Any] | None, out_dir: Path) -> str:
    """This experiment's section of RESULTS.md from its JSON output ``d`` (None: not run yet)."""
    if not d:
        return "## 3. Number of references\n\n(no results: run `scripts/ablate_references.py`)\n"
    out = ["## 3. Number of references (Fig. 7b)", ""]
    out.append(f"**The paper.** {PAPER_FIG7B} Here: the first n references in order (the paper's protocol) and "
               "every subset of n (mean, min, max), k_max = covering + 2, eta = 0.01, paper graph, every scenario. "
               "`independent`: the same references, one network each (no edges between references); "
               "`oracle`: right in *some* reference's local match (a perfect global pick); `orders`: the full set "
               "of references in every order (the paper's edges between references run one way, so the joint "
               "result depends on the order), min and max of P@100R over them.")
    out.append("")
    out.append(fig("references/references.png", "P@100R against the number of references"))
    rows = [{"scenario": s["scenario"], "n": s["n"], "first n": s["references (in order)"],
             "P@100R": s["p100r_paper"], "independent": s["p100r_independent"], "oracle": s["local_oracle"],
             "AUC": s["auc"], "subsets": s["subsets"], "mean P@100R": s["p100r_mean"],
             "min": s["p100r_min"], "max": s["p100r_max"], "mean independent": s["p100r_independent_mean"],
             "mean oracle": s["local_oracle_mean"], "orders": s.get("orders"),
             "orders min": s.get("p100r_orders_min"), "orders max": s.get("p100r_orders_max")}
            for s in d["summary"]]
    out.append(markdown_table(rows))
    return "\n".join(out)


def findings(d: dict[str, Any] | None) -> list[str]:
    """The measured findings of ``d`` for RESULTS.md, each sentence computed from the numbers it states."""
    if not d:
        return []
    out = []
    for name in dict.fromkeys(s["scenario"] for s in d["summary"]):
        sel = sorted([s for s in d["summary"] if s["scenario"] == name], key=lambda s: s["n"])
        if len(sel) < 2:
            continue
        g12 = sel[1]["p100r_paper"] - sel[0]["p100r_paper"]
        gm = sel[1]["p100r_mean"] - sel[0]["p100r_mean"]
        last = sel[-1]
        trend = [s["p100r_paper"] for s in sel]
        rising = all(b >= a - 1e-12 for a, b in zip(trend, trend[1:]))
        txt = (f"**{name}**: P@100R with the first n = 1..{last['n']} references in order "
               f"{', '.join(fmt(v) for v in trend)} ({'never falls' if rising else 'not monotone'}); one -> two "
               f"{100 * g12:+.1f} points (the paper: ~+15); averaged over every subset {fmt(sel[0]['p100r_mean'])} -> "
               f"{fmt(sel[1]['p100r_mean'])} ({100 * gm:+.1f}). A perfect pick would reach "
               f"{fmt(sel[1]['local_oracle'])} with two and {fmt(last['local_oracle'])} with {last['n']}; without the "
               f"edges between references {fmt(sel[1]['p100r_independent'])} and {fmt(last['p100r_independent'])}.")
        if (last.get("orders") or 0) > 1:
            txt += (f" Over all {last['orders']} orders of the {last['n']} references the joint network gives "
                    f"{fmt(last['p100r_orders_min'])} to {fmt(last['p100r_orders_max'])} (mean "
                    f"{fmt(last['p100r_orders_mean'])}) against {fmt(last['p100r_independent'])} uncoupled: "
                    + ("every order is below the uncoupled network." if last["p100r_orders_max"]
                       < last["p100r_independent"] - 1e-12 else
                       "the coupling's effect depends on the order." if last["p100r_orders_min"]
                       < last["p100r_independent"] - 1e-12 else "no order is below the uncoupled network."))
        out.append(txt)
    return out
