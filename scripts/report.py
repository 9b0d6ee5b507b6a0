#!/usr/bin/env python
"""Run the paper's experiments at a documented scale and write docs/RESULTS.md.

Runs, in order, each experiment script's named configuration (``report`` by default) into
``docs/results/<experiment>/`` -- k_max (``ablate_kmax``), eta and formulation
(``ablate_eta``), number of references (``ablate_references``), descriptors
(``ablate_descriptors``) and speed (``experiment_speed``) -- then writes ``RESULTS.md``
from their JSON outputs: the scale and seeds, every table, every figure, the paper's
numbers beside ours, the Gardens Point tables of ``scripts/reproduce_gardens_point.py``
(read from ``docs/results/gardens_point/``; ``--gardens-point run`` regenerates them
first) and the findings, each computed from the numbers it states.

    .venv/bin/python scripts/report.py                 # everything (~10 min on 2 cores, cold cache)
    .venv/bin/python scripts/report.py --reuse         # only rewrite RESULTS.md from the outputs
    .venv/bin/python scripts/report.py --conf quick --out /tmp/report   # CI scale
"""
from __future__ import annotations

import argparse
import copy
import importlib
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from placeenv.experiments import EXPERIMENTS as MODULES  # noqa: E402
from placeenv.experiments import (  # noqa: E402
    ExperimentError,
    is_rendered,
    markdown_table,
    split_entry,
    write_json_atomic,
    write_text_atomic,
)

#: experiment -> its script (each fronts a module with ``confs`` and ``main(conf, out_dir, *, workers)``)
EXPERIMENTS = {name: script for name, (_, script) in MODULES.items()}

confs: dict[str, dict[str, Any]] = {
    # what docs/RESULTS.md is made of
    "report": {"experiments": {name: "report" for name in EXPERIMENTS}, "gardens_point": "read"},
    # CI scale: every script's quick configuration
    "quick": {"experiments": {name: "quick" for name in EXPERIMENTS}, "gardens_point": "read"},
}

#: the paper's numbers (section V), for the tables beside ours
PAPER = {
    "table1": [  # IIIT-H, 3 references, test run 4, 1000 frames at 10 fps
        {"k_max": 40, "mean_err_m": 9.4858, "var": 23.1984, "pct7": 63.8, "pct10": 39.7, "pct15": 11.7},
        {"k_max": 70, "mean_err_m": 8.6064, "var": 17.2743, "pct7": 57.7, "pct10": 34.1, "pct15": 5.6},
        {"k_max": 100, "mean_err_m": 7.8319, "var": 13.2422, "pct7": 56.4, "pct10": 26.8, "pct15": 1.7},
    ],
    "fig6b": "Nordland (synchronised, two seasons, +-1 image): P@100R rises by ~10 % and ~22 % for the first and "
             "second decrement of k_max (the values are not given in the text).",
    "fig7b": "St Lucia (desynchronised, k_max = 50, TP within 15 m): P@100R +~15 % from one reference (B) to two "
             "(B + C); adding D, E, F improves it further, but less.",
    "fig13": "Gardens Point: ResNet features significantly outperform HOG in the same framework.",
    "table2": "Image matching without the max flow: 0.37 s (1 reference, 400 images), 0.64 s (2, 600); with the "
              "max flow 0.67 s and 1.38 s; SeqSLAM 0.09 s, ABLE-M 0.01 s at (1, 400); 2.7 GHz Core i7.",
}


def load(out: Path, name: str, stem: str | None = None) -> dict[str, Any] | None:
    f = out / "results" / name / f"{stem or name}.json"
    return json.loads(f.read_text()) if f.is_file() else None


def rel(path: str) -> str:
    return f"results/{path}"


def fig(path: str, alt: str) -> str:
    return f"![{alt}]({rel(path)})\n"


def fmt(v: Any, d: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.{d}f}"
    return str(v)


def pick(rows: list[dict], **kw) -> list[dict]:
    return [r for r in rows if all(r.get(k) == v for k, v in kw.items())]


# --------------------------------------------------------------------------- sections


def scale_section(results: dict[str, dict], run_conf: dict[str, Any], seconds: float | None,
                  rendered: list[str] | None = None) -> str:
    lines = ["## Scale, seeds and scenarios", ""]
    lines.append("Every experiment's configuration is the named one below (see the script's `confs`), recorded "
                 "with its results in `docs/results/<experiment>/<experiment>.json` together with the package "
                 "versions. Scenarios are `scenes` presets rendered with seed 0; runs are cached, so a second "
                 "report renders nothing. Everything but the timings is deterministic for a seed (the CSVs are "
                 "byte-identical between runs).")
    lines.append("")
    lines.append("| experiment | configuration |")
    lines.append("|---|---|")
    for name, c in run_conf["experiments"].items():
        lines.append(f"| {name} | `scripts/{EXPERIMENTS[name]}.py --conf {c}` |")
    lines.append("")
    seen: dict[str, dict] = {}
    for name in ("kmax", "eta", "references", "descriptors"):
        d = results.get(name)
        if d:
            for sname, fact in d.get("scenarios", {}).items():
                seen.setdefault(sname, fact)
    if seen:
        rows = []
        for sname, f in seen.items():
            conds = f.get("conditions", {})
            rows.append({
                "scenario": sname, "test": f"{f['test']} ({conds.get(f['test'], '?')})",
                "references": ", ".join(f"{r} ({conds.get(r, '?')})" for r in f["references"]),
                "frames (test / refs)": f"{f['test_frames']} / {', '.join(map(str, f['reference_frames']))}",
                "m per frame": round(f["metres_per_frame"], 2), "tolerance (m)": f["tolerance_m"],
                "true drift (frames)": f["true_drift_frames"], "covering k_max": f["covering_k_max"],
            })
        lines.append(markdown_table(rows, digits=2))
        lines.append("*True drift*: `max |true frame - j|` over references (the true frame is the reference frame "
                     "nearest in arc length). *Covering k_max*: the smallest window that holds a correct frame in "
                     "every reference for every query (stops make many frames correct, so it can be smaller "
                     "than the drift).")
        lines.append("")
    if seconds is not None:
        how = ("" if rendered is None else
               f", rendering {', '.join(rendered)} first" if rendered else
               "; every scenario was already rendered, a cold cache renders them first -- a few minutes more")
        lines.append(f"The whole report took {seconds / 60:.1f} min on this machine (2 cores, shared{how}).")
        lines.append("")
    return "\n".join(lines)


METRICS_NOTE = """## Two meanings of "precision at 100 % recall"

The paper (V-A) counts a *wrongly matched* query as a false positive and only a *rejected*
query as a false negative; accepting every query therefore reaches 100 % recall, and the
precision there is the share of correct matches. This report's **P@100R** (column
`p100r_paper`) is that number, and its PR curves (Figs. 6b, 7b) use that recall. The
project's metrics module follows VPR_Tutorial instead, where a wrong match also costs
recall, so 100 % recall needs *every* query right and its P@100R (`p100r`) is 0 after the
first mistake -- in most rows here and of Gardens Point. AUC is
VPR_Tutorial's (`auc`; `auc_paper` is the area under the paper's curve).
"""


def kmax_section(d: dict[str, Any] | None, out_dir: Path) -> str:
    if not d:
        return "## 1. k_max\n\n(no results: run `scripts/ablate_kmax.py`)\n"
    rows, facts = d["rows"], d["scenarios"]
    out = ["## 1. k_max on synchronised and desynchronised runs (Table I, Fig. 6b)", ""]
    out.append(f"**The paper.** {PAPER['fig6b']} IIIT-H (desynchronised, Table I): larger k_max lowers the error "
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
    out.append(markdown_table(PAPER["table1"], headers={"mean_err_m": "mean error (m)", "var": "variance",
                                                        "pct7": "% > 7 m", "pct10": "% > 10 m", "pct15": "% > 15 m"},
                              digits=2))
    return "\n".join(out)


def kmax_findings(d: dict[str, Any] | None) -> list[str]:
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
            out.append(txt)
    return out


def eta_section(d: dict[str, Any] | None) -> str:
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


def eta_findings(d: dict[str, Any] | None) -> list[str]:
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


def references_section(d: dict[str, Any] | None) -> str:
    if not d:
        return "## 3. Number of references\n\n(no results: run `scripts/ablate_references.py`)\n"
    out = ["## 3. Number of references (Fig. 7b)", ""]
    out.append(f"**The paper.** {PAPER['fig7b']} Here: the first n references in order (the paper's protocol) and "
               "every subset of n (mean, min, max), k_max = covering + 2, eta = 0.01, paper graph. "
               "`independent`: the same references, one network each (no edges between references); "
               "`oracle`: right in *some* reference's local match (a perfect global pick).")
    out.append("")
    out.append(fig("references/references.png", "P@100R against the number of references"))
    rows = [{"scenario": s["scenario"], "n": s["n"], "first n": s["references (in order)"],
             "P@100R": s["p100r_paper"], "independent": s["p100r_independent"], "oracle": s["local_oracle"],
             "AUC": s["auc"], "subsets": s["subsets"], "mean P@100R": s["p100r_mean"],
             "min": s["p100r_min"], "max": s["p100r_max"], "mean independent": s["p100r_independent_mean"],
             "mean oracle": s["local_oracle_mean"]} for s in d["summary"]]
    out.append(markdown_table(rows))
    return "\n".join(out)


def references_findings(d: dict[str, Any] | None) -> list[str]:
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
        out.append(
            f"**{name}**: one -> two references in order: P@100R {fmt(sel[0]['p100r_paper'])} -> "
            f"{fmt(sel[1]['p100r_paper'])} ({100 * g12:+.1f} points; the paper: ~+15); averaged over every "
            f"subset {fmt(sel[0]['p100r_mean'])} -> {fmt(sel[1]['p100r_mean'])} ({100 * gm:+.1f}); with all "
            f"{last['n']}: {fmt(last['p100r_paper'])}. A perfect pick would reach {fmt(sel[1]['local_oracle'])} "
            f"with two and {fmt(last['local_oracle'])} with {last['n']}; without the edges between references "
            f"{fmt(sel[1]['p100r_independent'])} and {fmt(last['p100r_independent'])}.")
    return out


def descriptors_section(d: dict[str, Any] | None) -> str:
    if not d:
        return "## 4. Descriptors\n\n(no results: run `scripts/ablate_descriptors.py`)\n"
    out = ["## 4. Descriptors (Fig. 13)", ""]
    out.append(f"**The paper.** {PAPER['fig13']} No pretrained network is installed here (nothing is "
               "downloaded), so the comparison is among the registered extractors, each made usable with the "
               "cosine cost (see `scripts/ablate_descriptors.py`); SeqSLAM and ABLE-M with their own features "
               "and scores run beside them in the same window.")
    out.append("")
    out.append(fig("descriptors/descriptors.png", "P@100R per descriptor"))
    rows = d["rows"]
    table, base = [], []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        for feat in dict.fromkeys(r["feature"] for r in pick(rows, scenario=name, method="maxflow")):
            mf = pick(rows, scenario=name, feature=feat, method="maxflow")
            nn = pick(rows, scenario=name, feature=feat, method="nearest")
            table.append({"scenario": name, "feature": feat, "dims": mf[0]["dims"],
                          "max-flow P@100R": mf[0]["p100r_paper"], "max-flow AUC": mf[0]["auc"],
                          "nearest P@100R": nn[0]["p100r_paper"] if nn else None,
                          "nearest AUC": nn[0]["auc"] if nn else None,
                          "ms/frame": d.get("extraction_ms_per_frame", {}).get(feat)})
        for r in pick(rows, scenario=name):
            if r["method"] not in ("maxflow", "nearest"):
                base.append({"scenario": name, "method": r["method"], "features": r["feature"], "k_max": r["k_max"],
                             "P@100R": r["p100r_paper"], "AUC": r["auc"]})
    out.append(markdown_table(table))
    if base:
        out.append("The baselines with their own features, same window:")
        out.append("")
        out.append(markdown_table(base))
    out.append("Extraction times (`ms/frame`) are measured on this shared machine, not reproducible to the byte.")
    out.append("")
    return "\n".join(out)


def speed_section(d: dict[str, Any] | None) -> str:
    if not d:
        return "## 5. Speed\n\n(no results: run `scripts/experiment_speed.py`)\n"
    out = ["## 5. Speed (Table II)", ""]
    out.append(f"**The paper.** {PAPER['table2']} Ours: synthetic descriptors of HOG's length at 320x180, "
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


def gardens_point_section(out_dir: Path) -> str:
    gp = out_dir / "results" / "gardens_point"
    out = ["## 6. Gardens Point Walking, the real data (Fig. 11)", ""]
    if not (gp / "paper_tol3.json").is_file():
        out.append("(no results: run `scripts/reproduce_gardens_point.py`)")
        return "\n".join(out) + "\n"
    out.append("From `scripts/reproduce_gardens_point.py` (another engineer's; outputs in `docs/results/gardens_point/`, "
               "full tables in its `README.md`, the paper's claims checked in `claims.md`). Three rotations, "
               "tolerance +-3 frames as in the paper; every query has a true match and every method matches "
               "every query, so R@1 here *is* the paper's P@100R. `paper`: k_max = 5, SeqSLAM/ABLE-M over the "
               "whole reference as published; `wide`: k_max = 100, every method over the whole reference (with "
               "k_max = 5 a uniform guess in the window is right 7 times in 11).")
    out.append("")
    methods = ("maxflow", "maxflow:eta=0.5", "seqslam", "ablem", "nearest", "random")
    for setting in ("paper", "wide"):
        f = gp / f"{setting}_tol3.json"
        if not f.is_file():
            continue
        d = json.loads(f.read_text())
        table = []
        for label, panel in d["panels"].items():
            byname = {r["name"]: r for r in panel["rows"]}
            row = {"panel": f"({label}) {panel['test']} vs {' + '.join(panel['references'])}"}
            for m in methods:
                if m in byname:
                    row[f"{m} AUC"] = byname[m]["auc"]
                    row[f"{m} P@100R"] = byname[m]["recall@1"]
            table.append(row)
        out.append(f"**{setting}** search ranges:")
        out.append("")
        out.append(markdown_table(table))
        out.append(fig(f"gardens_point/{setting}_tol3.png", f"Gardens Point PR curves, {setting}"))
    claims = gp / "claims.json"
    if claims.is_file():
        c = json.loads(claims.read_text()).get("3", [])
        agg: dict[tuple, list] = {}
        for x in c:
            agg.setdefault((x["claim"], x["setting"]), []).append(bool(x["holds"]))
        out.append("**The paper's Fig. 11 claims** (all rivals and per-reference variants, +-3 frames):")
        out.append("")
        out.append(markdown_table([{"claim": k[0], "setting": k[1], "holds": f"{sum(v)}/{len(v)}"}
                                   for k, v in agg.items()]))
    return "\n".join(out)


def descriptor_findings(d: dict[str, Any] | None) -> list[str]:
    if not d:
        return []
    rows, out = d["rows"], []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        mf = sorted(pick(rows, scenario=name, method="maxflow"), key=lambda r: -r["p100r_paper"])
        if not mf:
            continue
        rank = [r["feature"] for r in mf]
        hog = next((r for r in mf if r["feature"] == "hog"), None)
        nn_wins = sum(1 for r in mf for n in pick(rows, scenario=name, method="nearest", feature=r["feature"])
                      if n["p100r_paper"] > r["p100r_paper"])
        txt = (f"**{name}**: max-flow P@100R by feature, best first: "
               + ", ".join(f"{r['feature']} {fmt(r['p100r_paper'])}" for r in mf) + ".")
        if hog:
            txt += f" HOG (the paper's) ranks {rank.index('hog') + 1} of {len(rank)}."
        txt += f" Nearest neighbour in the same window beats max-flow with {nn_wins} of {len(mf)} features."
        out.append(txt)
    return out


def gardens_point_findings(out_dir: Path) -> list[str]:
    f = out_dir / "results" / "gardens_point" / "paper_tol3.json"
    if not f.is_file():
        return []
    d = json.loads(f.read_text())
    mf, e5, rnd = [], [], []
    for panel in d["panels"].values():
        by = {r["name"]: r for r in panel["rows"]}
        mf.append(by.get("maxflow", {}).get("recall@1"))
        e5.append(by.get("maxflow:eta=0.5", {}).get("recall@1"))
        rnd.append(by.get("random", {}).get("recall@1"))
    if None in mf or None in e5:
        return []
    return [f"**Gardens Point (real, synchronised, k_max = 5, +-3 frames)**: P@100R with the paper's eta = 0.01 "
            f"{', '.join(fmt(v) for v in mf)} in (a), (b), (c); with eta = 0.5 {', '.join(fmt(v) for v in e5)}; a "
            f"uniform guess in the window {fmt(rnd[0])}. More smoothing helps on synchronised runs, as on the "
            "Nordland-like ones in Section 2."]


def findings_section(results: dict[str, dict], out_dir: Path) -> str:
    out = ["## Findings", ""]
    out.append("### Measured (each sentence computed from the tables above)")
    out.append("")
    for s in (kmax_findings(results.get("kmax")) + references_findings(results.get("references"))
              + descriptor_findings(results.get("descriptors")) + gardens_point_findings(out_dir)):
        out.append(f"- {s}")
    out.append("")
    ef = eta_findings(results.get("eta"))
    if ef:
        out.append("eta, scenario by scenario:")
        out.append("")
        out += [f"- {s}" for s in ef]
        out.append("")
    out.append(EXPLANATIONS)
    return "\n".join(out)


#: the mechanisms behind the measured findings, each checked by a diagnostic in the tables
EXPLANATIONS = """### Why (the mechanisms, with the diagnostic that shows each)

- **The window is the matcher on synchronised runs.** With frame j at place j in every run,
  every k != 0 is a distractor: P@100R can only fall as the window widens (Section 1, and
  the per-reference test `test_sync_small_kmax_per_reference`). The paper's Nordland trend
  reproduces.
- **On desynchronised runs the window must cover the drift.** Below the covering k_max some
  queries have no correct frame in the window (`coverage` < 1), an upper bound no
  smoothing can beat; the controlled test asserts the covering window beats that bound.
- **The edges between references do not help here.** The occlusion edge (i, j, k) ->
  (i+1, j, k) ties the *same* shift k across references. Where the references are out of
  sync with each other (IIIT-H-like: every run its own stop-and-go) that is a false
  constraint, and the joint cut is far worse than one cut per reference at large k_max
  (Section 1, `independent P@100R`). Even where it is true (the synchronised
  Nordland-like runs) one network per reference is as good or better at every k_max: the
  tie makes the references' errors agree -- a distractor that is cheap in one reference
  drags the others' surfaces along -- so fewer queries have a right match in *some*
  reference (`oracle` against `independent oracle`) and the global pick loses the
  independent second opinions that several references are for. The exact graph, which pays
  rises as well as drops, ties harder still (Section 2's exact rows, five references).
- **The global pick compares raw costs across references.** A test frame's match is the
  reference whose local match is cheapest (eq. 8), right or wrong, and costs from
  different references are not on one scale (a reference in a condition far from the
  test's is dearer everywhere). The `oracle` column (right in some reference) against
  `P@100R` is what the pick loses (Section 3); the `picked` column of
  `results/references/references.md` shows how the picks spread over the references.
- **eta trades noise for rigidity, and the right amount depends on the truth's shape.** At
  eta = 0 every column is cut alone (single-frame matching in the window); with noisy costs
  the neighbours' votes (eta > 0) pay off. On synchronised runs the true surface is flat
  (k = 0 everywhere) and no eta is too large. On desynchronised runs the surface must
  climb and fall with every stop: the exact graph, which pays every change of k in both
  directions, along j and between references, gives way first (from eta ~ 0.1 on clean or
  mildly noisy costs, at eta >= 1 on very noisy ones); the paper's graph, where rises are
  free, tolerates more: on noisy costs it is best at eta ~ 1 and only eta = 10 is worse than
  no smoothing (on clean costs eta >= 0.1 already costs a little). The paper's eta = 0.01
  is close to no smoothing at all.
- **The paper's graph is not the optimum of a labelling energy.** Its one-sided smoothing
  leaves `energy gap` > 0 against the exact graph (Section 2), and it can cut a column twice
  (`double_cut_columns`); scored with the exact energy the exact labelling is never worse
  (a property test over random volumes and generated ones).
"""


# --------------------------------------------------------------------------- main


def write_report(out_dir: Path, run_conf: dict[str, Any], seconds: float | None = None,
                 rendered: list[str] | None = None) -> Path:
    """Write ``RESULTS.md`` from the experiments' outputs under ``out_dir/results``."""
    results = {name: load(out_dir, name) for name in EXPERIMENTS}
    refs = results.get("references")
    if refs is not None:
        refs["summary"] = refs.get("summary", [])
    parts = [
        "# PlaceMatch results: the paper's experiments, controlled",
        "",
        "Written by `scripts/report.py` (regenerate with `.venv/bin/python scripts/report.py`; "
        "`--reuse` rewrites this page from the outputs without running anything). Every table "
        "is also a CSV and a JSON (with its configuration, seed and package versions) in "
        "`docs/results/<experiment>/`; every figure is a PNG there.",
        "",
        scale_section(results, run_conf, seconds, rendered),
        METRICS_NOTE,
        kmax_section(results.get("kmax"), out_dir),
        eta_section(results.get("eta")),
        references_section(results.get("references")),
        descriptors_section(results.get("descriptors")),
        speed_section(results.get("speed")),
        gardens_point_section(out_dir),
        findings_section(results, out_dir),
    ]
    return write_text_atomic(out_dir / "RESULTS.md", "\n".join(parts))


def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True,
         reuse: bool = False) -> Path:
    """Run the configured experiments into ``out_dir/results/`` (unless ``reuse``) and write ``RESULTS.md``."""
    unknown = set(conf["experiments"]) - set(EXPERIMENTS)
    if unknown:
        raise ExperimentError(f"report: unknown experiment(s) {sorted(unknown)}; known: {list(EXPERIMENTS)}")
    modules = {name: importlib.import_module(MODULES[name][0]) for name in conf["experiments"]}
    for name, c in conf["experiments"].items():
        if c not in modules[name].confs:
            raise ExperimentError(f"report: {EXPERIMENTS[name]} has no configuration {c!r}; "
                                  f"choose from {list(modules[name].confs)}")
        modules[name].check_conf(copy.deepcopy(modules[name].confs[c]))
    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    if conf.get("gardens_point") == "run" and not reuse:
        subprocess.run([sys.executable, str(ROOT / "scripts" / "reproduce_gardens_point.py"),
                        "--out", str(out_dir / "results" / "gardens_point"), "--quiet"], check=True)
    timings = {}
    entries = {n: e for name, c in conf["experiments"].items()
               for n, e in modules[name].confs[c].get("scenarios", {}).items()}
    to_render = sorted(n for n, e in entries.items() if not is_rendered(split_entry(e)[0]))
    if not reuse:
        for name, c in conf["experiments"].items():
            t = time.perf_counter()
            print(f"== {name} ({c})", flush=True)
            if name == "speed":
                # its own process: BLAS must be single-threaded before numpy loads, and the
                # sizes are timed one at a time
                cmd = [sys.executable, str(ROOT / "scripts" / f"{EXPERIMENTS[name]}.py"), "--conf", c,
                       "--out", str(out_dir / "results" / name), "--workers", "1"] + ([] if progress else ["--quiet"])
                subprocess.run(cmd, check=True)
            else:
                modules[name].main(copy.deepcopy(modules[name].confs[c]), out_dir / "results" / name,
                                   workers=workers, progress=progress)
            timings[name] = time.perf_counter() - t
        write_json_atomic(out_dir / "results" / "report_timings.json",
                          {"seconds": timings, "conf": conf, "rendered": to_render})
    total, rendered = (time.perf_counter() - t0, to_render) if not reuse else _recorded(out_dir)
    path = write_report(out_dir, conf, total, rendered)
    print(f"wrote {path}")
    return path


def _recorded(out_dir: Path) -> tuple[float | None, list[str] | None]:
    f = out_dir / "results" / "report_timings.json"
    if not f.is_file():
        return None, None
    d = json.loads(f.read_text())
    return float(sum(d["seconds"].values())), d.get("rendered")


def cli(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--conf", default="report", help=f"named configuration: {', '.join(confs)} (default report)")
    p.add_argument("--out", type=Path, default=ROOT / "docs", help="folder of RESULTS.md and results/ (default docs/)")
    p.add_argument("--workers", type=int, default=None, help="processes per experiment (default: all cores)")
    p.add_argument("--reuse", action="store_true", help="only rewrite RESULTS.md from the existing outputs")
    p.add_argument("--gardens-point", choices=("read", "run"), default=None,
                   help="read docs/results/gardens_point/ (default) or run reproduce_gardens_point.py first")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.conf not in confs:
        p.error(f"--conf {args.conf!r}: unknown configuration; choose from {', '.join(confs)}")
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers {args.workers}: must be >= 1")
    conf = copy.deepcopy(confs[args.conf])
    if args.gardens_point:
        conf["gardens_point"] = args.gardens_point
    try:
        main(conf, args.out, workers=args.workers, progress=not args.quiet, reuse=args.reuse)
    except (ExperimentError, OSError, ValueError) as e:
        print(f"report.py: error: {e}", file=sys.stderr)
        return 2
    except subprocess.CalledProcessError as e:
        print(f"report.py: error: {' '.join(map(str, e.cmd))} failed with exit code {e.returncode}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(cli())
