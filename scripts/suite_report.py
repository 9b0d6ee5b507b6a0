#!/usr/bin/env python
"""The held-out suite's section of docs/RESULTS.md: ``placematch suite`` on every case, then
the summary (per half and method), the model check and the no-match detection.

    python scripts/suite_report.py                      # run the suite into docs/results/suite/
    python scripts/suite_report.py --reuse DIR          # from a finished `placematch suite --out DIR`

Writes ``docs/results/suite/{suite.md,suite.json,suite.png,section.md}``;
``scripts/report.py`` includes ``section.md`` in RESULTS.md.
"""
from __future__ import annotations

import argparse
import json
import shutil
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
             "hidden nodes (the 30-line whole-matrix shortest path), `velocity` the previous default.", "",
             "| half | " + " | ".join(f"{m} mean" for m in methods) + " | default min | default >= dag | no-match AUC "
             "(mean, min, >= 0.95) | model errors | truth - found (z/frame) |",
             "|---|" + "---:|" * len(methods) + "---:|---:|---|---:|---:|"]
    for h in ("tuning", "check"):
        cs = [c for c, v in cases.items() if v["default"]["half"] == h]
        means = [np.mean([cases[c][m]["accuracy"] for c in cs]) for m in methods]
        d = [cases[c]["default"] for c in cs]
        ge = sum(1 for c in cs if cases[c]["default"]["accuracy"] >= cases[c]["dag"]["accuracy"]) if "dag" in methods else 0
        aucs = [x["no_match_auc"] for x in d if x["no_match_auc"] is not None]
        errs = sum(1 for x in d if x["model"] and x["model"]["verdict"] == "model error")
        gap = np.mean([x["model"]["gap_per_frame"] for x in d if x["model"]])
        lines.append(f"| {h} ({len(cs)}) | " + " | ".join(f"{v:.3f}" for v in means)
                     + f" | {min(x['accuracy'] for x in d):.3f} | {ge} of {len(cs)} | {np.mean(aucs):.3f}, "
                     f"{min(aucs):.3f}, {sum(a >= 0.95 for a in aucs)} of {len(aucs)} | {errs} of {len(cs)} | {gap:.3f} |")
    lines += ["", "Per source (check half, default): " + "; ".join(
        f"{s} {np.mean([v['default']['accuracy'] for c, v in cases.items() if c.startswith(s + '/') and v['default']['half'] == 'check']):.3f}"
        for s in record.get("sources", ("nordland", "gardens"))) + ".", ""]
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reuse", type=Path, default=None, help="a finished `placematch suite --out DIR`")
    args = ap.parse_args()
    src = args.reuse
    if src is None:
        from placeenv.cli import main as cli

        src = OUT.parent / ".suite-run"
        if cli(["suite", "--methods", METHODS, "--out", str(src), "--force"]) != 0:
            raise SystemExit("the suite failed")
    OUT.mkdir(parents=True, exist_ok=True)
    for name in ("suite.md", "suite.json", "suite.png"):
        shutil.copyfile(src / name, OUT / name)
    record = json.loads((OUT / "suite.json").read_text())
    tmp = OUT / ".section.md.tmp"
    tmp.write_text(section(record) + "\n")
    tmp.replace(OUT / "section.md")
    print((OUT / "section.md").read_text())


if __name__ == "__main__":
    main()
