"""Reproduce the paper's Gardens Point comparison (Fig. 11, Table II) -- honestly.

Three rotations, each folder tested against the other two (the paper's Fig. 11 panels,
identified from the text and Fig. 13's caption):

    (a) test day_right,   references day_left + night_right
    (b) test night_right, references day_left + day_right
    (c) test day_left,    references night_right + day_right

Two search settings (:data:`aligner.compare.confs`), both with **every method in one
window** and the published whole-reference runs as their own labelled rows:

    paper   k_max = 5 (the paper's), eta = 0.01, the paper's graph and HOG (hog-paper);
            every method inside j +- 5; seqslam:whole and ablem:whole as published
    wide    k_max = 100 for every method; every baseline also over the whole reference

Gardens Point is frame-synchronised (frame i is the same place in all three folders), so
the trivial ``diagonal`` (frame j = frame j) scores 1.000 and every table shows it: it is
the floor, not a rival. With k_max = 5 a uniform guess inside the window (``random``) is
right 7 times in 11 at a 3-frame tolerance, so the k_max = 5 numbers mostly measure the
window; "wide" is where the matching does the work. Every run is scored at the paper's
tolerance (+-3 frames) and VPR-Bench's (+-2). Per-reference runs of max-flow, SeqSLAM and
ABLE-M show what the second reference adds; labelled variants (:data:`VARIANTS`) show why
the published settings fail where they do. The paper's claims are checked against each
rival both in the same window and over the whole reference (``rival window``).

Writes to --out (default docs/results/gardens_point/): ``<setting>_tol<T>.md/.json`` (one
table per rotation), ``<setting>_tol<T>.png`` (Fig. 11 layout, one panel per rotation),
``claims.md/.json`` (the paper's claims checked against these runs) and ``README.md``
(everything in one page). Everything but the seconds is deterministic for a seed.

    .venv/bin/python scripts/reproduce_gardens_point.py [--data DIR] [--out DIR] [--size 320x180]
"""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aligner.compare import (  # noqa: E402
    Comparison,
    confs,
    format_table,
    load_inputs,
    run_methods,
    versions,
    write_json_atomic,
    write_text_atomic,
)
from aligner.baselines.ablem import variants as ablem_variants  # noqa: E402
from aligner.metrics import GroundTruth, PRCurve  # noqa: E402
from aligner.plots.pr import plot_pr_panels  # noqa: E402
from aligner.sequences import parse_size  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "gardens_point_walking"
OUT = ROOT / "docs" / "results" / "gardens_point"

#: Fig. 11 panels: (label, test, references)
ROTATIONS = (
    ("a", "day_right", ("day_left", "night_right")),
    ("b", "night_right", ("day_left", "day_right")),
    ("c", "day_left", ("night_right", "day_right")),
)
SETTINGS = ("paper", "wide")
TOLERANCES = (3, 2)
#: recall levels at which "max-flow beats SeqSLAM at recall > 20 %" is checked
RECALL_LEVELS = (0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


#: variants beyond the paper's settings, each answering one "why" (labelled method:variant)
VARIANTS = {
    # eta = 0.01 makes occlusion edges 100x cheaper than shift edges: almost no smoothing
    "maxflow:eta=0.5": ("maxflow", {"eta": 0.5}),
    # the project's earlier HOG (9 bins, 2x2-cell blocks): how much the paper's HOG matters
    "maxflow:hog-blocks": ("maxflow", {"descriptor": "hog-blocks"}),
    # OpenSeqSLAM's contrast enhancement flattens the broad minima of slowly changing frames
    "seqslam:no-ce": ("seqslam", {"contrast_enhancement": False}),
    # the invariant image assumes daylight (Planckian) illumination; at night it does not hold
    "ablem:grey": ("ablem", {"descriptor_conf": {"illumination_invariant": False}}),
    # the project's earlier ABLE-M (whole-patch LDB, bit counts, L frames), not OpenABLE's
    "ablem:whole-patch": ("ablem", ablem_variants["whole-patch"]),
}
#: rivals of the claims: the same-window run and the published whole-reference one
RIVAL_WINDOWS = {"": "same", ":whole": "whole"}


def setting_conf(name: str, seed: int, size: tuple[int, int]) -> dict[str, Any]:
    conf = copy.deepcopy(confs[name])
    conf["seed"] = seed
    conf["size"] = size
    conf["per_reference"] = ["maxflow", "seqslam", "ablem", "seqslam:whole", "ablem:whole"]
    methods = {}
    for key, mconf in conf["methods"].items():
        methods[key] = mconf
        for vkey, (base, extra) in VARIANTS.items():
            if base == key:  # same search range as the method it varies
                methods[vkey] = {**copy.deepcopy(mconf), **extra}
    conf["methods"] = methods
    return conf


def interpolated_precision(curve: PRCurve, r: float) -> float:
    """Best precision at recall >= r (the usual interpolation); 0 when r is never reached."""
    ok = curve.recall >= r - 1e-12
    return float(curve.precision[ok].max()) if ok.any() else 0.0


def check_claims(results: dict, tol: int) -> list[dict[str, Any]]:
    """The paper's V-D claims, each checked in every setting against every rival's window.

    A rival is the best-over-references run or a per-reference run, in max-flow's window
    (``rival window`` "same") or over the whole reference as published ("whole"). The floor
    rows check max-flow against the trivial diagonal (right by construction here).
    """
    out = []
    for setting in SETTINGS:
        for label, test, refs in ROTATIONS:
            comp, gt = results[(setting, label)]
            g = gt.with_tolerance(tol)
            rows = {r["name"]: r for r in comp.evaluate(g)}
            curves = comp.curves(g)
            mf = curves["maxflow"]
            for suffix, window in RIVAL_WINDOWS.items():
                seq = f"seqslam{suffix}"
                for rival in [seq, *[f"{seq}[{r}]" for r in refs]]:
                    if rival not in curves:
                        continue
                    # only recall levels some curve reaches: at an unreached level both are 0
                    levels = [r for r in RECALL_LEVELS
                              if max(interpolated_precision(mf, r), interpolated_precision(curves[rival], r)) > 0]
                    wins = [interpolated_precision(mf, r) >= interpolated_precision(curves[rival], r) for r in levels]
                    out.append({
                        "claim": "max-flow beats SeqSLAM at recall > 20 % (all panels)",
                        "setting": setting, "panel": label, "rival": rival, "rival_window": window,
                        "holds": bool(levels) and all(wins), "recall_levels_won": f"{sum(wins)}/{len(levels)}",
                        "maxflow_auc": rows["maxflow"]["auc"], "rival_auc": rows[rival]["auc"],
                    })
                able = f"ablem{suffix}"
                for rival in [able, *[f"{able}[{r}]" for r in refs]]:
                    if rival not in rows:
                        continue
                    claim = ("ABLE-M beats max-flow in (a)" if label == "a"
                             else f"max-flow significantly beats ABLE-M in ({label})")
                    out.append({
                        "claim": claim, "setting": setting, "panel": label, "rival": rival, "rival_window": window,
                        "holds": (rows[rival]["auc"] > rows["maxflow"]["auc"] if label == "a"
                                  else rows["maxflow"]["auc"] > rows[rival]["auc"] + 0.1),
                        "maxflow_auc": rows["maxflow"]["auc"], "rival_auc": rows[rival]["auc"],
                    })
            if "diagonal" in rows:
                out.append({
                    "claim": "(floor) max-flow beats the trivial diagonal", "setting": setting, "panel": label,
                    "rival": "diagonal", "rival_window": "k=0",
                    "holds": rows["maxflow"]["auc"] > rows["diagonal"]["auc"],
                    "maxflow_auc": rows["maxflow"]["auc"], "rival_auc": rows["diagonal"]["auc"],
                })
    return out


def auc_matrix(results: dict, tol: int) -> str:
    """AUC of every method (rows) in every panel and setting (columns), one Markdown table."""
    cols = [(s, lab) for s in SETTINGS for lab, _, _ in ROTATIONS]
    table: dict[str, dict] = {}
    for setting, label in cols:
        comp, gt = results[(setting, label)]
        refs = dict((lab, r) for lab, _, r in ROTATIONS)[label]
        for row in comp.evaluate(gt.with_tolerance(tol)):
            name = row["name"]
            for i, r in enumerate(refs):  # per-reference rows by role, so panels line up
                name = name.replace(f"[{r}]", f"[ref{i + 1}]")
            table.setdefault(name, {})[(setting, label)] = row
    head = "| method | " + " | ".join(f"{s} ({lab})" for s, lab in cols) + " |"
    lines = [head, "|---|" + "---:|" * len(cols)]
    for name, cells in table.items():
        vals = []
        for c in cols:
            r = cells.get(c)
            vals.append("" if r is None else f"{r['auc']:.2f} {r['window']}")
        lines.append(f"| {name} | " + " | ".join(vals) + " |")
    return "\n".join(lines) + "\n"


def timing_table(results: dict) -> str:
    """Table II analogue: mean seconds (descriptors + matching) over the panels, 'paper' setting."""
    acc: dict[str, list[float]] = {}
    for label, _, refs in ROTATIONS:
        comp, _ = results[("paper", label)]
        for run in comp.runs:
            key = (run.method, len(run.references))
            acc.setdefault(key, []).append(run.seconds)
    lines = ["| method | 1 reference (400 images) | 2 references (600 images) |", "|---|---:|---:|"]
    for method in dict.fromkeys(m for m, _ in acc):
        one = acc.get((method, 1))
        two = acc.get((method, 2))
        fmt = lambda v: f"{np.mean(v):.2f} s" if v else "n/a"  # noqa: E731
        lines.append(f"| {method} | {fmt(one)} | {fmt(two)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=DATA, help="the gardens_point_walking folder (read-only)")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--size", type=parse_size, default=(320, 180),
                   help="frame size for every method (default 320x180: HOG keeps the paper's 32x18 cells)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    args = p.parse_args(argv)
    for _, test, refs in ROTATIONS:
        for name in (test, *refs):
            if not (args.data / name).is_dir():
                p.error(f"--data {args.data}: no folder {name}/ (expected day_left, day_right, night_right)")

    t_start = time.perf_counter()
    results: dict[tuple[str, str], tuple[Comparison, GroundTruth]] = {}
    jobs = [(s, r) for r in ROTATIONS for s in SETTINGS]
    loaded: dict[str, Any] = {}
    for setting, (label, test, refs) in tqdm(jobs, desc="gardens point", unit="run", disable=args.quiet):
        if label not in loaded:
            loaded[label] = load_inputs(args.data / test, [args.data / r for r in refs], args.size,
                                        colour=True, names=list(refs))
        inputs = loaded[label]
        comp = run_methods(setting_conf(setting, args.seed, args.size), inputs, progress=False)
        gt = GroundTruth.identity(len(inputs.test), len(refs), TOLERANCES[0])
        results[(setting, label)] = (comp, gt)

    args.out.mkdir(parents=True, exist_ok=True)
    readme = ["# Gardens Point Walking: the paper's Fig. 11 comparison, reproduced", "",
              f"Frames resized to {args.size[0]}x{args.size[1]}; seed {args.seed}; "
              f"generated by `scripts/reproduce_gardens_point.py`. Compact tables: `summary.md`; "
              "claims: `claims.md`.", ""]
    for setting in SETTINGS:
        for tol in TOLERANCES:
            stem = f"{setting}_tol{tol}"
            md, js, panels = [], {}, {}
            for label, test, refs in ROTATIONS:
                comp, gt = results[(setting, label)]
                g = gt.with_tolerance(tol)
                rows = comp.evaluate(g)
                title = f"({label}) test {test} vs {' + '.join(refs)}, ±{tol} frames, {setting}"
                md.append(format_table(rows, title))
                js[label] = {"test": test, "references": list(refs), "rows": rows}
                panels[f"({label}) {test} vs {' + '.join(refs)}"] = comp.curves(g)
            text = "\n".join(md)
            write_text_atomic(args.out / f"{stem}.md", text)
            write_json_atomic(args.out / f"{stem}.json", {
                "setting": setting, "tolerance_frames": tol, "panels": js,
                "conf": setting_conf(setting, args.seed, args.size), "seed": args.seed,
                "versions": versions(),
            })
            plot_pr_panels(panels, args.out / f"{stem}.png",
                           f"Gardens Point, {setting} search ranges, tolerance ±{tol} frames", dpi=80)
            readme += [f"## {setting}, tolerance ±{tol} frames", "", f"![PR curves]({stem}.png)", "", text]

    claims = {tol: check_claims(results, tol) for tol in TOLERANCES}
    lines = ["| claim | setting | panel | rival | rival window | holds | recall levels won | max-flow AUC | "
             "rival AUC |", "|---|---|---|---|---|---|---|---:|---:|"]
    for tol in TOLERANCES:
        for c in claims[tol]:
            lines.append(f"| {c['claim']} (±{tol}) | {c['setting']} | ({c['panel']}) | {c['rival']} | "
                         f"{c['rival_window']} | {'yes' if c['holds'] else 'no'} | {c.get('recall_levels_won', '')} | "
                         f"{c['maxflow_auc']:.3f} | {c['rival_auc']:.3f} |")
    claims_md = "\n".join(lines) + "\n"
    summary = []
    for tol in TOLERANCES:
        summary += [f"### AUC, tolerance ±{tol} frames (ref1/ref2 = the panel's references in order)", "",
                    auc_matrix(results, tol)]
    summary += ["### Seconds (descriptors + matching; Table II analogue, 'paper' setting)", "",
                timing_table(results)]
    write_text_atomic(args.out / "summary.md", "\n".join(summary))
    write_text_atomic(args.out / "claims.md", claims_md)
    write_json_atomic(args.out / "claims.json", {str(t): c for t, c in claims.items()})
    readme += ["## The paper's claims, checked", "", claims_md,
               f"Total time {time.perf_counter() - t_start:.1f} s."]
    write_text_atomic(args.out / "README.md", "\n".join(readme) + "\n")
    if not args.quiet:
        print(claims_md)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
