"""Experiment 2: the occlusion weight eta and the formulation (paper vs exact).

eta scales the occlusion edges (eq. 5): at eta = 0 every column of the network is cut on
its own (single-frame matching inside the window), larger eta makes the matching surface
stiffer. The paper fixes eta = 0.01 and does not vary it. ``formulation="paper"`` is the
directed graph as written, whose smoothing is one-sided (only a *drop* of the surface along
j or i is paid); ``"exact"`` adds the reverse edges that make the min cut the optimum of a
two-sided labelling energy (Ishikawa 2003).

For every scenario, cost-noise level and eta both formulations run on the same cost volume
(k_max fixed per scenario: ``"covering"`` = the ground truth's covering k_max + 2). Noise is
seeded Gaussian noise added to the costs, its sigma a multiple of the standard deviation of
the scenario's (inside-the-reference) costs -- the controlled version of a worse descriptor.
Besides the metrics every row has:

- ``double_cut_columns``: columns the paper graph cut more than once;
- ``exact_energy``: the exact energy of the row's labelling, and ``energy_gap`` its excess
  over the exact labelling's (>= 0 by construction: the exact cut is the optimum);
- ``labels_differ``: the share of columns whose label differs from the exact labelling's.

The report runs it on the St Lucia-like and Nordland-like scenarios, not the IIIT-H-like
one: that one's drift needs k_max ~ 300 (1.5 M nodes), where Boykov-Kolmogorov's time grows
steeply with eta (measured on it: 5 s at eta = 0.01, 41 s at eta = 1 in the paper graph,
164 s in the exact one).

Noisy settings are drawn ``noise_seeds`` times; ``eta.csv`` has every draw, ``eta.md`` and
the figure their means. Writes ``eta.csv/.json/.md`` and ``eta.png``.

    .venv/bin/python scripts/ablate_eta.py --conf quick --out /tmp/eta
"""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from aligner.costs import OUTSIDE_COST
from placeenv.experiments.tables import fig, fmt, pick
from placematch_io.execution import Executor

from placeenv.experiments import (
    ExperimentError,
    check_entries,
    covering_k_max,
    cut_labels,
    describe_setup,
    evaluate,
    exact_energy,
    markdown_table,
    prepare_setups,
    run_maxflow,
    run_parallel,
    task_cache,
    save_figure,
    scaled_thresholds,
    scenarios,
    setup_costs,
    shared,
    write_results,
    write_text_atomic,
)

ETAS = [0.0, 0.001, 0.01, 0.1, 1.0, 10.0]

confs: dict[str, dict[str, Any]] = {
    "quick": {
        "scenarios": scenarios("quick", "iiith-like"),
        "feature": "hog",
        "tolerance_m": 6.0,  # default; every scenario sets its own
        "k_max": "covering",
        "eta": ETAS,
        "formulations": ["paper", "exact"],
        "noise": [0.0, 1.0],
        "noise_seeds": [0, 1, 2],
    },
    "report": {
        "scenarios": scenarios("report", "stlucia-like", "nordland-like"),
        "feature": "hog",
        "tolerance_m": 6.0,  # default; every scenario sets its own
        "k_max": "covering",
        "eta": ETAS,
        "formulations": ["paper", "exact"],
        "noise": [0.0, 0.5, 1.0],
        "noise_seeds": [0, 1, 2],
    },
}

#: frames added to the covering k_max, so the window is not tight at its edge
COVER_MARGIN = 2


def check_conf(conf: dict[str, Any]) -> dict[str, Any]:
    need = {"scenarios", "feature", "tolerance_m", "k_max", "eta", "formulations", "noise", "noise_seeds"}
    missing = need - set(conf)
    if missing:
        raise ExperimentError(f"eta conf: missing key(s) {sorted(missing)}")
    k = conf["k_max"]
    if k != "covering" and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
        raise ExperimentError(f"eta conf: k_max must be 'covering' or an integer >= 1, got {k!r}")
    if any(not isinstance(e, (int, float)) or e < 0 for e in conf["eta"]):
        raise ExperimentError(f"eta conf: eta values must be numbers >= 0, got {conf['eta']!r}")
    bad = [f for f in conf["formulations"] if f not in ("paper", "exact")]
    if bad or "exact" not in conf["formulations"]:
        raise ExperimentError(f"eta conf: formulations must include 'exact' (the energy reference), got {conf['formulations']!r}")
    if any(not isinstance(s, (int, float)) or s < 0 for s in conf["noise"]):
        raise ExperimentError(f"eta conf: noise levels must be numbers >= 0, got {conf['noise']!r}")
    seeds = conf["noise_seeds"]
    if not seeds or any(isinstance(v, bool) or not isinstance(v, int) for v in seeds):
        raise ExperimentError(f"eta conf: noise_seeds must be a non-empty list of integers, got {seeds!r}")
    check_entries(conf["scenarios"], conf["tolerance_m"])
    return conf


def scenario_k_max(conf: dict[str, Any], setup) -> int:
    return covering_k_max(setup.gt) + COVER_MARGIN if conf["k_max"] == "covering" else int(conf["k_max"])


def cost_std(cost: np.ndarray) -> float:
    inside = cost[cost != OUTSIDE_COST]
    return float(inside.std()) if inside.size else 0.0


def run_task(task: tuple[str, float, int, float, dict[str, Any]]) -> list[dict[str, Any]]:
    """One task, scenario x noise draw x eta: every formulation on the same (noisy) cost volume."""
    name, noise, seed, eta, conf = task
    setup = shared()["setups"][name]
    k = shared()["k_max"][name]
    cost = shared()["costs"][name]
    sigma = noise * shared()["cost_std"][name]
    runs = {f: run_maxflow(setup, k_max=k, eta=eta, formulation=f, noise=sigma, noise_seed=seed, cost=cost)
            for f in conf["formulations"]}
    labels = {f: cut_labels(a.source_side) for f, a in runs.items()}
    noisy = runs["exact"].cost  # the volume the cuts were made on (noise included)
    energies = {f: exact_energy(noisy, eta, labels[f]) for f in runs}
    rows = []
    for f, a in runs.items():
        rows.append({
            "scenario": name, "noise": noise, "noise_seed": seed, "sigma": sigma, "formulation": f, "eta": eta,
            "k_max": k,
            **evaluate(a, setup.gt, error_thresholds_m=shared()["thresholds"][name]),
            "double_cut_columns": a.double_cut_columns,
            "exact_energy": energies[f],
            "energy_gap": energies[f] - energies["exact"],
            "energy_gap_rel": (energies[f] - energies["exact"]) / energies["exact"] if energies["exact"] > 0 else 0.0,
            "labels_differ": float((labels[f] != labels["exact"]).mean()),
        })
    return rows


MEANS = ("auc", "p100r_paper", "r1", "mean_err_m", "energy_gap", "energy_gap_rel", "labels_differ",
         "double_cut_columns")


def mean_over_seeds(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Rows averaged over noise draws: one per (scenario, noise, formulation, eta), sorted by eta."""
    groups: dict[tuple, list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["scenario"], r["noise"], r["formulation"], r["eta"]), []).append(r)
    out = []
    for (name, noise, f, eta), rs in groups.items():
        row = {"scenario": name, "noise": noise, "formulation": f, "eta": eta, "k_max": rs[0]["k_max"], "draws": len(rs)}
        row.update({k: float(np.mean([r[k] for r in rs])) for k in MEANS})
        out.append(row)
    return sorted(out, key=lambda r: (r["scenario"], r["noise"], r["formulation"], r["eta"]))


def plot(rows: list[dict[str, Any]], conf: dict[str, Any], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["scenario"] for r in rows))
    noises = list(conf["noise"])
    fig, axes = plt.subplots(len(names), len(noises), figsize=(3.4 * len(noises), 2.9 * len(names)), squeeze=False)
    for a, name in enumerate(names):
        for b, noise in enumerate(noises):
            ax = axes[a][b]
            for f, ls in (("paper", "-"), ("exact", "--")):
                sel = mean_over_seeds([r for r in rows if r["scenario"] == name and r["noise"] == noise
                                       and r["formulation"] == f])
                if not sel:
                    continue
                es = [r["eta"] for r in sel]
                ax.plot(es, [r["p100r_paper"] for r in sel], ls, marker="o", ms=3, color="tab:red", label=f"P@100R {f}")
                ax.plot(es, [r["auc"] for r in sel], ls, marker="s", ms=3, color="tab:blue", label=f"AUC {f}")
            ax.set_xscale("symlog", linthresh=1e-3)
            ax.set_ylim(0, 1.02)
            ax.set_xlabel("eta (0 at the left)")
            ax.set_title(f"{name}, cost noise {noise:g} sd", fontsize=8)
            ax.grid(alpha=0.3)
    h, lab = axes[0][0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=4, fontsize=7, frameon=False, bbox_to_anchor=(0.5, -0.06))
    fig.tight_layout()
    return save_figure(fig, path, dpi=72)


COLUMNS = ("scenario", "noise", "formulation", "eta", "k_max", "draws", "auc", "p100r_paper", "r1", "mean_err_m",
           "double_cut_columns", "energy_gap_rel", "labels_differ")


def prepare(conf: dict[str, Any], *, workers: int | None, progress: bool) -> dict[str, Any]:
    """The data every task reads: setups, their k_max, clean cost volumes and cost spreads, thresholds."""
    setups = prepare_setups(conf["scenarios"], feature=conf["feature"], tolerance_m=conf["tolerance_m"],
                            workers=workers, progress=progress)
    ks = {n: scenario_k_max(conf, s) for n, s in setups.items()}
    costs = {n: setup_costs(s, ks[n]) for n, s in setups.items()}
    return {"setups": setups, "k_max": ks, "costs": costs, "cost_std": {n: cost_std(c) for n, c in costs.items()},
            "thresholds": {n: scaled_thresholds(s) for n, s in setups.items()}}


def make_tasks(conf: dict[str, Any], data: dict[str, Any]) -> list[tuple[str, float, int, float, dict[str, Any]]]:
    """Every independent (scenario, noise, noise seed, eta); clean costs need one draw only."""
    return [(n, float(z), int(seed), float(e), conf) for n in data["setups"] for z in conf["noise"]
            for seed in (conf["noise_seeds"] if z > 0 else conf["noise_seeds"][:1]) for e in conf["eta"]]


def write_outputs(conf: dict[str, Any], data: dict[str, Any], results: list[list[dict[str, Any]]],
                  out_dir: Path) -> list[dict[str, Any]]:
    """The reduce: the tasks' rows -> ``eta.csv/.json/.md`` and ``eta.png`` in ``out_dir``; returns the rows."""
    rows = [r for rs in results for r in rs]
    out_dir = Path(out_dir)
    write_results(out_dir, "eta", rows, conf, {"means": mean_over_seeds(rows),
                                               "scenarios": {n: describe_setup(s) for n, s in data["setups"].items()},
                                               "k_max": data["k_max"], "cost_std": data["cost_std"]})
    means = mean_over_seeds(rows)
    md = markdown_table(means, COLUMNS)
    write_text_atomic(out_dir / "eta.md", "Means over the noise draws (every draw in eta.csv):\n\n" + md)
    plot(rows, conf, out_dir / "eta.png")
    print(md)
    return rows


def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True,
         executor: Executor | None = None, cache_dir: Path | None = None) -> list[dict[str, Any]]:
    """Run the eta x formulation x noise grid of ``conf``; write the outputs to ``out_dir``; return the rows."""
    conf = check_conf(conf)
    data = prepare(conf, workers=workers, progress=progress)
    results = run_parallel(run_task, make_tasks(conf, data), workers=workers, shared_data=data, desc="eta",
                           progress=progress, executor=executor,
                           cache=task_cache(out_dir, conf, cache_dir))
    return write_outputs(conf, data, results, out_dir)


# --------------------------------------------------------------------------- the report's section


def section(d: dict[str, Any] | None, out_dir: Path) -> str:
    """This experiment's section of RESULTS.md from its JSON output ``d`` (None: not run yet)."""
    if not d:
        return "## 2. eta and formulation\n\n(no results: run `scripts/ablate_eta.py`)\n"
    rows = d.get("means") or d["rows"]
    out = ["## 2. eta and the formulation (paper vs exact)", ""]
    out.append("**The paper** fixes eta = 0.01 and uses its directed graph, whose occlusion edges are cut only "
               "where the surface *drops* (one-sided smoothing). Here eta in 0 ... 10, both graphs, on the same "
               "cost volume, clean and with seeded Gaussian noise added to the costs (sigma = a multiple of the "
               "costs' own standard deviation; the mean over the configured noise draws); k_max = covering + 2. "
               "`energy gap` = exact energy of the row's labelling minus the exact optimum's.")
    out.append("")
    out.append(fig("eta/eta.png", "P@100R and AUC against eta"))
    names = list(dict.fromkeys(r["scenario"] for r in rows))
    for name in names:
        noises = sorted({r["noise"] for r in pick(rows, scenario=name)})
        etas = sorted({r["eta"] for r in pick(rows, scenario=name)})
        table = []
        for z in noises:
            for f in ("paper", "exact"):
                row = {"noise (sd)": z, "graph": f}
                for e in etas:
                    r = pick(rows, scenario=name, noise=z, formulation=f, eta=e)
                    row[f"eta={e:g}"] = r[0]["p100r_paper"] if r else None
                table.append(row)
        out.append(f"**{name}**: P@100R (k_max {pick(rows, scenario=name)[0]['k_max']})")
        out.append("")
        out.append(markdown_table(table))
        gaps = [r for r in pick(d["rows"], scenario=name, formulation="paper") if r["eta"] > 0]
        if gaps:
            table = []
            for e in sorted({r["eta"] for r in gaps}):
                g = [r for r in gaps if r["eta"] == e]
                table.append({"eta": f"{e:g}", "max energy gap (% of optimum)": 100 * max(r["energy_gap_rel"] for r in g),
                              "max labels differing (%)": 100 * max(r["labels_differ"] for r in g),
                              "max columns cut twice": max(r["double_cut_columns"] for r in g)})
            out.append("The paper graph's labelling against the exact optimum (every draw, every noise level):")
            out.append("")
            out.append(markdown_table(table, digits=2))
    return "\n".join(out)


def findings(d: dict[str, Any] | None) -> list[str]:
    """The measured findings of ``d`` for RESULTS.md, each sentence computed from the numbers it states."""
    if not d:
        return []
    rows = d.get("means") or d["rows"]
    out = []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        for z in sorted({r["noise"] for r in pick(rows, scenario=name)}):
            for f in ("paper", "exact"):
                sel = sorted(pick(rows, scenario=name, noise=z, formulation=f), key=lambda r: r["eta"])
                if not sel:
                    continue
                p0 = sel[0]["p100r_paper"] if sel[0]["eta"] == 0 else None
                best = max(sel, key=lambda r: r["p100r_paper"])
                if p0 is None:
                    continue
                worse = [r["eta"] for r in sel if r["eta"] > 0 and r["p100r_paper"] < p0 - 1e-12]
                out.append(f"{name}, noise {z:g} sd, {f} graph: eta = 0 gives {fmt(p0)}, the best is eta = "
                           f"{best['eta']:g} ({fmt(best['p100r_paper'])})"
                           + (f"; worse than eta = 0 at eta = {', '.join(f'{e:g}' for e in worse)}" if worse
                              else "; every eta > 0 at least as good as eta = 0") + ".")
    return out
