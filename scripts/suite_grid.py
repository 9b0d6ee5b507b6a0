#!/usr/bin/env python
"""The default against a grid of hand-set settings, case by case, on both halves of the suite.

    python scripts/suite_grid.py [--sources nordland,gardens] [--seeds 0,1] [--out docs/results/suite]

Issue 24 asks the default to be within 3 points of the best of >= 24 hand-set settings on
every check case: a default that is far below some setting on a case is one a user would
have to tune. The grid (24 settings): line half-length 10 / 20 / 30 x hidden cost -0.5 /
-1 / -1.5 / -2 x jump cost 1 / 2 (z units); the default (20, -1, 2) is one of them. The
sequence costs are computed once per case and half-length, the search once per setting.

Writes ``grid.md`` (per case: the default, the best setting and its accuracy, the gap;
per half: the cases within 3 points) and ``grid.json`` (every setting's accuracy per case).
"""
from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]

HALVES = (10, 20, 30)
HIDDEN = (-0.5, -1.0, -1.5, -2.0)
JUMP = (1.0, 2.0)
#: within this many points (share of frames) of the best setting counts as "as good"
POINTS = 0.03


def settings() -> list[tuple[int, float, float]]:
    return list(itertools.product(HALVES, HIDDEN, JUMP))


def run_case(case: Any, store: Any) -> dict[str, float]:
    from aligner import global_align, suite

    t = store.get(case.source, case.test_run, global_align.DEFAULT_DESCRIPTOR)[case.test_index]
    rs = [store.get(case.source, r, global_align.DEFAULT_DESCRIPTOR)[i] for r, i in zip(case.ref_runs, case.ref_index)]
    out: dict[str, float] = {}
    for half in HALVES:
        cost = global_align.global_costs(t, rs, half)
        for hidden, jump in itertools.product(HIDDEN, JUMP):
            res = global_align.align_global(t, rs, hidden_cost=hidden, jump_cost=jump, half_length=half,
                                            keep_costs=False, costs=cost)
            out[f"{half}/{hidden}/{jump}"] = suite.accuracy(case, res)
    return out


def main() -> None:
    from aligner import global_align, suite

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sources", default=",".join(suite.SOURCES))
    ap.add_argument("--seeds", default="0,1")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "results" / "suite")
    args = ap.parse_args()
    cases = suite.build_cases(args.sources.split(","), [int(s) for s in args.seeds.split(",")])
    store = suite.DescriptorStore()
    default = f"{global_align.HALF_LENGTH}/{global_align.HIDDEN_COST}/{global_align.JUMP_COST}"
    rows = []
    for case in tqdm(cases, desc="grid", unit="case"):
        acc = run_case(case, store)
        assert default in acc, f"the default {default} is not in the grid"
        best = max(acc, key=lambda k: (acc[k], k == default))
        rows.append({"case": case.name, "half": case.half, "default": acc[default], "best": acc[best],
                     "best_setting": best, "settings": acc})
    lines = [f"Default (half-length/hidden/jump) {default} against the best of {len(settings())} settings "
             f"(half-length {HALVES} x hidden {HIDDEN} x jump {JUMP}), per case; within {POINTS:.2f} counts as as good.", ""]
    for half in ("tuning", "check"):
        sel = [r for r in rows if r["half"] == half]
        gaps = np.array([r["best"] - r["default"] for r in sel])
        per_setting = {k: float(np.mean([r["settings"][k] for r in sel])) for k in sel[0]["settings"]}
        top = max(per_setting, key=per_setting.get)
        lines += [f"**{half}** ({len(sel)} cases): default within {POINTS:.2f} of the best on {int((gaps <= POINTS).sum())} of "
                  f"{len(sel)}; mean gap {gaps.mean():.3f}, largest {gaps.max():.3f}; default mean {np.mean([r['default'] for r in sel]):.3f}, "
                  f"oracle (best per case) mean {np.mean([r['best'] for r in sel]):.3f}, best single setting {top} mean "
                  f"{per_setting[top]:.3f}.", ""]
    lines += ["| case | half | default | best | best setting | gap |", "|---|---|---:|---:|---|---:|"]
    for r in sorted(rows, key=lambda r: (r["half"], -(r["best"] - r["default"]))):
        lines.append(f"| {r['case']} | {r['half']} | {r['default']:.3f} | {r['best']:.3f} | {r['best_setting']} | "
                     f"{r['best'] - r['default']:.3f} |")
    from placematch_io import write_text_atomic

    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "grid.md", "\n".join(lines) + "\n")
    write_text_atomic(args.out / "grid.json", json.dumps({"default": default, "settings": [list(s) for s in settings()],
                                                          "rows": rows}, indent=1) + "\n")
    print("\n".join(lines[:6]))


if __name__ == "__main__":
    main()
