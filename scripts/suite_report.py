#!/usr/bin/env python
"""The held-out suite's section of docs/RESULTS.md: ``placematch suite`` on every case, then
the summary (per half and method), the model check and the no-match detection.

    python scripts/suite_report.py                      # run the suite into docs/results/suite/
    python scripts/suite_report.py --reuse DIR [DIR ...]  # from finished `placematch suite --out DIR` runs

Writes ``docs/results/suite/{suite.md,suite.json,suite.png,section.md}``;
``scripts/report.py`` includes ``section.md`` in RESULTS.md.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

METHODS = "default,dag,dag-no-hidden,nearest,velocity"
OUT = ROOT / "docs" / "results" / "suite"


def section(record: dict) -> str:
    rows = record["rows"]
    methods = record["methods"]
    cases = {}
    for r in rows:
        cases.setdefault(r["case"], {})[r["method"]] = r
    lines = ["## 8. The default on the held-out suite (issue 24)", "",
             "Written by `scripts/suite_report.py` (`placematch suite --methods " + ",".join(methods) + "`; every row "
             "in `docs/results/suite/suite.md` and `.json`, the figure `suite.png`). "
             f"{len(cases)} cases from Nordland (1,788 cross-season frames at 64x32), Gardens Point and the long "
             "generated route (`generated`: three synchronised runs of 3,000 frames, day, dusk and winter, at 320x240; "
             "`generated64`: the same frames at 64x32), each a seeded "
             "stretch of the route re-timed (2x, 3x, 0.5x, smooth 0.4-2x, stop-and-go, two speeds), cut (a middle "
             "third; the test longer than the reference), with a detour the reference never saw, or against 2-4 "
             "references of different coverage and speed. Even seeds are the tuning half (every constant of the "
             "default was chosen there), odd seeds the check half. A frame is right when matched within +-2 frames "
             "or, without a true match, not matched. `dag` is Naseer et al.'s graph as published (node cost "
             "1 / similarity, fan-out 4, hidden nodes at the median row cost), `dag-no-hidden` the same without "
             "hidden nodes (the 30-line whole-matrix shortest path), `velocity` the previous default, `seqslam` "
             "OpenSeqSLAM's algorithm at its parameters (`aligner/baselines/seqslam.py`; its first and last ds/2 "
             "test frames get no match and count as wrong).", "",
             "| half | " + " | ".join(f"{m} mean" for m in methods) + " | default min | default >= dag | no-match AUC "
             "(mean, min, >= 0.95) | model errors | truth - found (z/frame) |",
             "|---|" + "---:|" * len(methods) + "---:|---:|---|---:|---:|"]
    for h in ("tuning", "check"):
        cs = [c for c, v in cases.items() if v["default"]["half"] == h]
        lines.append(f"| {h} ({len(cs)}) | " + " | ".join(_mean(cases, cs, m) for m in methods) + " | " + _summary(cases, cs) + " |")
    lines += ["", "A method's mean is over the cases it ran on (the generated sources' cases ran the default and "
              "the baselines `dag`, `dag-no-hidden` and `nearest`; `velocity` and `seqslam` ran on Nordland and "
              "Gardens Point). Per source and half:", "",
              "| source | half | cases | " + " | ".join(methods) + " | default min | default >= dag | no-match AUC "
              "(mean, min, >= 0.95) | model errors | truth - found (z/frame) |",
              "|---|---|---:|" + "---:|" * len(methods) + "---:|---:|---|---:|---:|"]
    for src in record.get("sources", ("nordland", "gardens")):
        for h in ("tuning", "check"):
            cs = [c for c, v in cases.items() if c.startswith(src + "/") and v["default"]["half"] == h]
            if cs:
                lines.append(f"| {src} | {h} | {len(cs)} | " + " | ".join(_mean(cases, cs, m) for m in methods) + " | "
                             + _summary(cases, cs) + " |")
    lines.append("")
    worst = sorted((v["default"] for v in cases.values()), key=lambda x: x["accuracy"])[:5]
    lines += ["The five hardest cases for the default: " + "; ".join(f"{w['case']} ({w['frames']} frames) {w['accuracy']:.3f}"
                                                             for w in worst) + ".", ""]
    lines += ["The model check: for every case the energy of the ground-truth path under the default's model "
              "against the energy of the path returned. The search is exact, so a returned path never costs more "
              "than the truth; where it costs less (\"model error\") the model prefers a wrong path, by the mean "
              "gap shown per frame. The previous default's robust z-scores along rows *and* columns failed this "
              "check by a wide margin on a 1,000-frame pair (issue 24: -6136 found against -4625 truth, about 1.5 "
              f"z per frame); the row-only background with sequence costs leaves {_mean_gap(cases):.3f} z per frame "
              "on average, mostly in stretches where the right line and a neighbouring one are nearly as cheap.", ""]
    if "velocity" in methods:
        lines += before_after(cases)
    grid = OUT / "grid.md"
    if grid.is_file():
        text = grid.read_text().split("\n")
        lines += ["Against a grid of hand-set settings (`scripts/suite_grid.py`, every case in `docs/results/suite/grid.md`): "
                  + text[0], ""] + [t for t in text[1:] if t.startswith("**")] + [""]
    bench = OUT / "bench.md"
    if bench.is_file():
        lines += ["Speed and memory (`scripts/bench_global.py`, its table as printed, in `docs/results/suite/bench.md`; "
                  "each row a fresh process, the synthetic place field, 2 shared cores):", "", bench.read_text().strip(), ""]
    old = OUT / "desync_old_suite.md"
    if old.is_file():
        lines += [old.read_text().strip(), ""]
    return "\n".join(lines)


def _mean(cases: dict, cs: list, method: str) -> str:
    got = [cases[c][method]["accuracy"] for c in cs if method in cases[c]]
    return f"{np.mean(got):.3f}" if got else "-"


def _summary(cases: dict, cs: list) -> str:
    """The default's min, its count at or above dag, the no-match AUC and the model check, over ``cs``."""
    d = [cases[c]["default"] for c in cs]
    with_dag = [c for c in cs if "dag" in cases[c]]
    ge = sum(1 for c in with_dag if cases[c]["default"]["accuracy"] >= cases[c]["dag"]["accuracy"])
    aucs = [x["no_match_auc"] for x in d if x["no_match_auc"] is not None]
    auc = f"{np.mean(aucs):.3f}, {min(aucs):.3f}, {sum(a >= 0.95 for a in aucs)} of {len(aucs)}" if aucs else "-"
    checked = [x["model"] for x in d if x["model"]]
    errs = sum(1 for x in checked if x["verdict"] == "model error")
    gap = f"{np.mean([x['gap_per_frame'] for x in checked]):.3f}" if checked else "-"
    return (f"{min(x['accuracy'] for x in d):.3f} | {ge} of {len(with_dag)} | {auc} | {errs} of {len(checked)} | {gap}")


def _mean_gap(cases: dict) -> float:
    gaps = [v["default"]["model"]["gap_per_frame"] for v in cases.values() if v["default"].get("model")]
    return float(np.mean(gaps)) if gaps else float("nan")


def before_after(cases: dict) -> list[str]:
    """The model check of the previous default (velocity) beside the default's, on the cases
    both models can express the truth of (one reference covering every test frame)."""
    lines = ["The model check before (the previous default, `velocity`: its row-and-column z-scores, its "
             "velocity prior with the eta and speeds it chose, over the whole reference) and after (the default), "
             "on the cases both can express the truth of (one reference that covers every test frame; the velocity "
             "chain has no hidden state). \"Search error\": the truth is cheaper than what the search returned "
             "(the velocity chain searches a band around its coarse path; the default's search is exact).", "",
             "| half | cases | before: model errors | before: search errors | after: model errors | after: search errors |",
             "|---|---:|---:|---:|---:|---:|"]
    for h in ("tuning", "check"):
        both = [v for v in cases.values() if v["default"]["half"] == h and v.get("velocity", {}).get("model")]
        count = lambda key, verdict: sum(1 for v in both if v[key]["model"].get("verdict") == verdict)
        lines.append(f"| {h} | {len(both)} | {count('velocity', 'model error')} | {count('velocity', 'search error')} | "
                     f"{count('default', 'model error')} | {count('default', 'search error')} |")
    return lines + [""]


def combine(dirs: list[Path]) -> dict:
    """Several `placematch suite --out` records as one: rows of a later folder replace those
    of an earlier one for the same case and method; methods and sources in order seen."""
    record: dict = {"methods": [], "sources": [], "rows": []}
    rows: dict = {}
    for d in dirs:
        r = json.loads((d / "suite.json").read_text())
        for k, v in r.items():
            if k in ("methods", "sources"):
                record[k] += [x for x in v if x not in record[k]]
            elif k != "rows":
                record.setdefault(k, v)
        for row in r["rows"]:
            rows[(row["case"], row["method"])] = row
    record["rows"] = list(rows.values())
    return record


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reuse", type=Path, nargs="+", default=None,
                    help="finished `placematch suite --out DIR` folders (later ones win for the same case and method)")
    args = ap.parse_args()
    dirs = args.reuse
    if dirs is None:
        from placeenv.cli import main as cli

        dirs = [OUT.parent / ".suite-run"]
        if cli(["suite", "--methods", METHODS, "--out", str(dirs[0]), "--force"]) != 0:
            raise SystemExit("the suite failed")
    OUT.mkdir(parents=True, exist_ok=True)
    record = combine(dirs)
    from aligner import suite
    from placematch_io import write_text_atomic

    results = [suite.CaseResult(**{k: row[k] for k in suite.CaseResult.__dataclass_fields__}) for row in record["rows"]]
    write_text_atomic(OUT / "suite.md", suite.table(results))
    write_text_atomic(OUT / "suite.json", json.dumps(record, indent=1, default=float) + "\n")
    suite.figure(results, OUT / "suite.png")
    write_text_atomic(OUT / "section.md", section(record) + "\n")
    print((OUT / "section.md").read_text())


if __name__ == "__main__":
    main()
