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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from placematch_io import execution  # noqa: E402
from placeenv.experiments import EXPERIMENTS as MODULES  # noqa: E402
from placeenv.experiments.tables import fig, fmt  # noqa: E402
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

def module(name: str) -> Any:
    """The experiment module ``name`` (its ``confs``, ``main``, ``section`` and ``findings``)."""
    return importlib.import_module(MODULES[name][0])


def load(out: Path, name: str, stem: str | None = None) -> dict[str, Any] | None:
    f = out / "results" / name / f"{stem or name}.json"
    return json.loads(f.read_text()) if f.is_file() else None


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


def gp_p100r(row: dict[str, Any]) -> float:
    """The paper's P@100R of a Gardens Point row (older outputs without it: R@1, equal when every query matches)."""
    return row.get("p_at_100r_paper", row["recall@1"])


def gardens_point_section(out_dir: Path) -> str:
    gp = out_dir / "results" / "gardens_point"
    out = ["## 6. Gardens Point Walking, the real data (Fig. 11)", ""]
    if not (gp / "paper_tol3.json").is_file():
        out.append("(no results: run `scripts/reproduce_gardens_point.py`)")
        return "\n".join(out) + "\n"
    out.append("From `scripts/reproduce_gardens_point.py` (outputs in `docs/results/gardens_point/`, "
               "full tables in its `README.md`, the paper's claims checked in `claims.md`). Three rotations, "
               "tolerance +-3 frames as in the paper; P@100R is the paper's (every query matched: the share "
               "right). Every method searches the same window; `:whole` rows are SeqSLAM / ABLE-M over the whole "
               "reference as published. `paper`: k_max = 5, the paper's HOG (`hog-paper`); `wide`: k_max = 100. "
               "The data are frame-synchronised, so the trivial `diagonal` (frame j = frame j) scores 1.000 by "
               "construction: it is the floor these numbers are read against, with `random` (a uniform guess in "
               "the window, right 7 times in 11 at k_max = 5).")
    out.append("")
    methods = ("maxflow", "maxflow:eta=0.5", "maxflow:hog-blocks", "seqslam", "seqslam:whole", "ablem",
               "ablem:whole", "nearest", "random", "diagonal")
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
                    row[f"{m} P@100R"] = gp_p100r(byname[m])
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
            agg.setdefault((x["claim"], x["setting"], x.get("rival_window", "")), []).append(bool(x["holds"]))
        out.append("**The paper's Fig. 11 claims** (all rivals and per-reference variants, +-3 frames; "
                   "`rival window` same = inside max-flow's window, whole = as published):")
        out.append("")
        out.append(markdown_table([{"claim": k[0], "setting": k[1], "rival window": k[2], "holds": f"{sum(v)}/{len(v)}"}
                                   for k, v in agg.items()]))
    return "\n".join(out)


def gardens_point_findings(out_dir: Path) -> list[str]:
    f = out_dir / "results" / "gardens_point" / "paper_tol3.json"
    if not f.is_file():
        return []
    d = json.loads(f.read_text())
    got: dict[str, list] = {}
    for panel in d["panels"].values():
        by = {r["name"]: r for r in panel["rows"]}
        for m in ("maxflow", "maxflow:eta=0.5", "seqslam", "seqslam:whole", "random", "diagonal"):
            got.setdefault(m, []).append(gp_p100r(by[m]) if m in by else None)
    if None in got["maxflow"] or None in got["maxflow:eta=0.5"]:
        return []

    def ps(m: str) -> str:
        return ", ".join(fmt(v) for v in got[m]) if None not in got[m] else "n/a"

    return [f"**Gardens Point (real, synchronised, k_max = 5, +-3 frames)**: P@100R with the paper's eta = 0.01 "
            f"{ps('maxflow')} in (a), (b), (c); with eta = 0.5 {ps('maxflow:eta=0.5')}; SeqSLAM in the same window "
            f"{ps('seqslam')}, over the whole reference {ps('seqslam:whole')}; a uniform guess in the window "
            f"{ps('random')}; the trivial diagonal {ps('diagonal')}. On frame-synchronised data more smoothing "
            "moves max-flow towards the diagonal, which is right by construction: these numbers say how close a "
            "method gets to that floor, not how well it matches."]


def findings_section(results: dict[str, dict], out_dir: Path) -> str:
    out = ["## Findings", ""]
    out.append("### Measured (each sentence computed from the tables above)")
    out.append("")
    measured = [s for name in ("kmax", "references", "descriptors") for s in module(name).findings(results.get(name))]
    for s in measured + gardens_point_findings(out_dir):
        out.append(f"- {s}")
    out.append("")
    ef = module("eta").findings(results.get("eta"))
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
- **The edges between references do not help here, and their effect depends on the order
  of the references.** The occlusion edge (i, j, k) -> (i+1, j, k) ties the *same* shift k
  across references, one way only. Where the references are out of sync with each other
  (IIIT-H-like: every run its own stop-and-go) that is a false constraint, and the joint cut
  is worse than one cut per reference at large k_max (Section 1, `independent P@100R`).
  Section 3's `orders` columns give the joint result over every order of the references
  against the one uncoupled number; Section 1's `oracle` against `independent oracle` says
  whether the loss is in the local matches or in the global pick (the findings above state
  which, scenario by scenario). The exact graph, which pays rises as well as drops, ties
  harder still (Section 2's exact rows, five references).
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


#: sections written by other scripts, included as they are: (path under results/, how to make it)
INCLUDED_SECTIONS = (
    ("desync/section.md", "`.venv/bin/python scripts/desync_suite.py`"),
    ("suite/section.md", "`.venv/bin/python scripts/suite_report.py`"),
    ("learned_agent/section.md", "`scripts/train_agent.py` runs (the `[rl]` extra), reported by hand"),
    ("agents/global_agent.md", "`.venv/bin/python scripts/compare_agents.py --out docs/results/agents`"),
)


def included_section(out_dir: Path, rel: str, how: str) -> str:
    """A section another script wrote (``results/<rel>``), or a line saying how to make it."""
    path = out_dir / "results" / rel
    if path.is_file():
        return path.read_text().rstrip() + "\n"
    return f"_(`results/{rel}` is missing: make it with {how}.)_\n"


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
        *(module(name).section(results.get(name), out_dir) for name in EXPERIMENTS),
        gardens_point_section(out_dir),
        findings_section(results, out_dir),
        *(included_section(out_dir, rel, how) for rel, how in INCLUDED_SECTIONS),
    ]
    return write_text_atomic(out_dir / "RESULTS.md", "\n".join(parts))


def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True,
         reuse: bool = False, executor: Any = None) -> Path:
    """Run the configured experiments into ``out_dir/results/`` (unless ``reuse``) and write ``RESULTS.md``.

    ``executor`` (a :class:`placematch_io.execution.Executor`, default: ``workers`` local
    processes) runs every experiment's tasks; speed is timed in its own process, locally."""
    unknown = set(conf["experiments"]) - set(EXPERIMENTS)
    if unknown:
        raise ExperimentError(f"report: unknown experiment(s) {sorted(unknown)}; known: {list(EXPERIMENTS)}")
    modules = {name: module(name) for name in conf["experiments"]}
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
                                   workers=workers, progress=progress, executor=executor)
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
    execution.add_arguments(p, what="each experiment's settings")
    p.add_argument("--reuse", action="store_true", help="only rewrite RESULTS.md from the existing outputs")
    p.add_argument("--gardens-point", choices=("read", "run"), default=None,
                   help="read docs/results/gardens_point/ (default) or run reproduce_gardens_point.py first")
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    if args.conf not in confs:
        p.error(f"--conf {args.conf!r}: unknown configuration; choose from {', '.join(confs)}")
    try:
        executor = execution.Executor.from_args(args)
    except execution.ExecutionError as e:
        p.error(str(e))
    conf = copy.deepcopy(confs[args.conf])
    if args.gardens_point:
        conf["gardens_point"] = args.gardens_point
    try:
        with executor:
            main(conf, args.out, workers=args.workers, progress=not args.quiet, reuse=args.reuse, executor=executor)
    except (ExperimentError, OSError, ValueError) as e:
        print(f"report.py: error: {e}", file=sys.stderr)
        return 2
    except subprocess.CalledProcessError as e:
        print(f"report.py: error: {' '.join(map(str, e.cmd))} failed with exit code {e.returncode}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(cli())
