#!/usr/bin/env python
"""The project's SeqSLAM beside a public C++ SeqSLAM (TimQuelch/seqslam) on cross-season Nordland.

Project rows (:mod:`aligner.baselines.seqslam`, test = winter, reference = summer):

- ``openseqslam``: the default, OpenSeqSLAM's parameters and steps;
- ``openseqslam, flat patch = 0``: the same with a flat 8x8 patch stored as 0, what
  OpenSeqSLAM's MATLAB does (``127 + NaN`` cast to uint8) and the extractor does not;
- ``project-previous``: the module's configuration before it was checked against OpenSeqSLAM;
- ``openseqslam`` and ``project-previous`` at the C++ config.json's sequence length and
  velocities (ds 30, v 0.9-1.6): does a gap come from the parameters or the implementation?

Reference rows come from files given with ``--reference-matches LABEL=FILE`` (CSV with the
columns ``query,source_frame,best_reference,valid``: test frame, the winter frame it shows,
the summer frame matched, 1 if the C++ search filled that column). This script never builds
or runs external code: the C++ output is read from disk. A file whose ``source_frame`` is
not ``0 .. n-1`` is a re-timed case; the project runs on the same frames.

Accuracy: the share of *all* test frames matched within +-2 frames of the truth (a frame
left unmatched counts as wrong). Writes ``results.md``, ``results.json`` and
``seqslam_paths.png`` (the enhanced difference matrix with both paths) into ``--out``.

    .venv/bin/python scripts/compare_seqslam.py [--data DIR] [--out DIR] \\
        [--reference-matches "C++, own config.json=FILE" ...]
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from aligner.atomic import jsonable, save_figure, write_json_atomic, write_text_atomic  # noqa: E402
from aligner.baselines import run_baseline  # noqa: E402
from aligner.baselines import seqslam as S  # noqa: E402
from aligner.descriptors import get_extractor  # noqa: E402
from aligner.sequences import load_sequence  # noqa: E402

TOLERANCE = 2
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "nordland_trimmed_first_half"
DEFAULT_OUT = ROOT / "docs" / "results" / "seqslam"
FLAT_ZERO = "openseqslam, flat patch = 0 (MATLAB)"

#: project rows: label -> conf over the module's default (FLAT_ZERO: the default on edited descriptors)
ROWS: dict[str, dict[str, Any]] = {
    "openseqslam (default)": {},
    FLAT_ZERO: {},
    "project-previous": S.confs["project-previous"],
    "openseqslam, C++'s sequence (ds 30, v 0.9-1.6)": {"ds": 30, "v_min": 0.9, "v_max": 1.6},
    "project-previous, C++'s sequence (ds 30, v 0.9-1.6)": {
        **S.confs["project-previous"], "ds": 30, "v_min": 0.9, "v_max": 1.6, "v_step": 0.05},
}
REQUIRED = ("query", "source_frame", "best_reference", "valid")


class CompareError(ValueError):
    """Bad input to the comparison; the message names it."""


@dataclass
class Reference:
    label: str
    path: Path
    source_frame: np.ndarray
    best: np.ndarray  # -1 where the C++ search gave no score


def read_reference(spec: str) -> Reference:
    """``LABEL=FILE`` -> the C++ run's matches (checked before any work)."""
    label, sep, file = spec.rpartition("=")
    if not sep or not label or not file:
        raise CompareError(f"--reference-matches {spec!r}: expected LABEL=FILE")
    path = Path(file)
    if not path.is_file():
        raise CompareError(f"--reference-matches {label!r}: no file {path}")
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    missing = [c for c in REQUIRED if not rows or c not in rows[0]]
    if missing:
        raise CompareError(f"{path}: missing column(s) {missing}; need {list(REQUIRED)}")
    q = np.array([int(r["query"]) for r in rows])
    if not np.array_equal(q, np.arange(len(rows))):
        raise CompareError(f"{path}: the query column must be 0 .. {len(rows) - 1} in order")
    src = np.array([int(r["source_frame"]) for r in rows])
    best = np.array([int(r["best_reference"]) if r["valid"] == "1" else -1 for r in rows])
    return Reference(label, path, src, best)


def flat_patches_zero(desc: np.ndarray, size: tuple[int, int], patch: int) -> np.ndarray:
    """OpenSeqSLAM's flat patches: every value of a patch 127 -> 0.

    With ``127 + round(z)`` a textured patch has some ``|z| >= sqrt(63/64) > 0.5`` (the
    sample std is 1), so a patch of 127s everywhere is exactly a flat one.
    """
    w, h = size
    p = desc.reshape(len(desc), h // patch, patch, w // patch, patch)
    flat = np.all(p == 127.0, axis=(2, 4), keepdims=True)
    return np.where(flat, 0.0, p).reshape(desc.shape).astype(np.float32)


def accuracy(best: np.ndarray, truth: np.ndarray) -> float:
    """Share of all test frames matched within ``TOLERANCE`` (unmatched frames are wrong)."""
    return float(np.mean((best >= 0) & (np.abs(best - truth) <= TOLERANCE)))


def case_name(src: np.ndarray, n: int) -> str:
    return "synchronised" if np.array_equal(src, np.arange(n)) else f"re-timed ({len(src)} of {n} frames)"


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def plot(cases: dict[str, dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(cases), 2, figsize=(13, 6 * len(cases)), squeeze=False)
    for row, (name, c) in zip(axes, cases.items()):
        dd, truth = c["DD"], c["truth"]
        lo, hi = np.percentile(dd, [1, 99])
        j = np.arange(dd.shape[1])
        a = min(600, len(truth) // 3)  # 200 frames from 600 on (a shorter test: from its first third)
        for ax, zoom in zip(row, (None, (a, min(a + 200, len(truth) - 1)))):
            ax.imshow(dd, cmap="Greys", vmin=lo, vmax=hi, aspect="auto", interpolation="nearest", alpha=0.55)
            ax.plot(j, truth, color="tab:green", lw=0.8, label="truth")
            for k, (label, best, colour) in enumerate(c["paths"]):
                ok = best >= 0
                # the C++ as rings under the project's dots: where both agree both stay visible
                style = dict(marker="o", mfc="none", ms=5 if zoom else 2.5) if k == 0 and len(c["paths"]) > 1 else \
                    dict(marker=".", ms=3 if zoom else 1.2)
                ax.plot(j[ok], best[ok], ls="none", color=colour, label=label, **style)
            ax.set_xlabel("test frame (winter)")
            ax.set_ylabel("reference frame (summer)")
            if zoom:
                a, b = zoom
                ax.set_xlim(a, b)
                ax.set_ylim(truth[b] + 40, truth[a] - 40)
                ax.set_title(f"{name}: test frames {a}-{b}")
            else:
                ax.set_title(f"{name}: OpenSeqSLAM's enhanced difference matrix")
            ax.legend(loc="lower left", fontsize=8, markerscale=4)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)


def table(cases: dict[str, dict[str, Any]]) -> str:
    names = list(cases)
    rows = list(dict.fromkeys(r for c in cases.values() for r in c["accuracy"]))
    head = "| method | " + " | ".join(f"{n} (±{TOLERANCE})" for n in names) + " |"
    lines = [head, "|---|" + "---:|" * len(names)]
    for r in rows:
        vals = [f"{cases[n]['accuracy'][r]:.3f}" if r in cases[n]["accuracy"] else "–" for n in names]
        lines.append(f"| {r} | " + " | ".join(vals) + " |")
    return "\n".join(lines)


def main(data: Path, out: Path, reference_specs: list[str]) -> dict[str, Any]:
    refs = [read_reference(s) for s in reference_specs]
    for folder in ("summer", "winter"):
        if not (data / folder).is_dir():
            raise CompareError(f"--data {data}: no folder {folder}/ (expected the Nordland summer/winter pair)")
    extractor = get_extractor("seqslam")
    size, patch = tuple(extractor.conf["size"]), int(extractor.conf["patch"])
    summer = extractor(load_sequence(data / "summer", size=size).images)
    winter = extractor(load_sequence(data / "winter", size=size).images)
    n = len(winter)
    for r in refs:
        if r.source_frame.min() < 0 or r.source_frame.max() >= n:
            raise CompareError(f"{r.path}: source_frame outside 0 .. {n - 1} (the data has {n} winter frames)")

    # one case per distinct test (re-timing); the synchronised pair always
    tests: dict[str, np.ndarray] = {"synchronised": np.arange(n)}
    for r in refs:
        tests.setdefault(case_name(r.source_frame, n), r.source_frame)
        if not np.array_equal(tests[case_name(r.source_frame, n)], r.source_frame):
            raise CompareError(f"{r.path}: same case name but other frames than an earlier file")
    cases: dict[str, dict[str, Any]] = {}
    work = [(c, label) for c in tests for label in ROWS]
    results: dict[tuple[str, str], Any] = {}
    for c, label in tqdm(work, desc="project SeqSLAM", unit="run"):
        src = tests[c]
        x, y = winter[src], summer
        if label == FLAT_ZERO:
            x, y = flat_patches_zero(x, size, patch), flat_patches_zero(y, size, patch)
        results[c, label] = run_baseline("seqslam", x, [y], ROWS[label])
    for c, src in tests.items():
        acc: dict[str, float] = {}
        paths = [("project, openseqslam", results[c, "openseqslam (default)"].best_frame, "tab:red")]
        for label in ROWS:
            acc[f"project: {label}"] = accuracy(results[c, label].best_frame, src)
        mine = [r for r in refs if case_name(r.source_frame, n) == c]
        for r in mine:
            acc[f"C++ TimQuelch/seqslam: {r.label}"] = accuracy(r.best, src)
        if mine:  # the case's first file is drawn (the C++ at its own config, as the README runs it)
            paths.insert(0, (f"C++, {mine[0].label}", mine[0].best, "tab:cyan"))
        dd = S.enhance_contrast(S.difference_matrix(winter[src], summer), S.default_conf["contrast_window"])
        cases[c] = {"accuracy": acc, "frames": len(src), "truth": src, "DD": dd, "paths": paths}

    out.mkdir(parents=True, exist_ok=True)
    plot(cases, out / "seqslam_paths.png")
    record = {
        "data": os.path.relpath(data.resolve(), ROOT), "tolerance": TOLERANCE, "seed": None,  # deterministic: nothing is drawn
        "test": "winter", "reference": "summer",
        "project_rows": {label: {**S.default_conf, **conf} for label, conf in ROWS.items()},
        "reference_files": [{"label": r.label, "file": r.path.name, "sha256": sha256(r.path)} for r in refs],
        "cases": {c: {"frames": v["frames"], "accuracy": v["accuracy"],
                      "unmatched": {label: int((results[c, label].best_frame < 0).sum()) for label in ROWS}}
                  for c, v in cases.items()},
    }
    text = (f"# SeqSLAM against TimQuelch/seqslam (generated by scripts/compare_seqslam.py)\n\n"
            f"Nordland, test = winter, reference = summer ({data.name}); share of all test frames within "
            f"±{TOLERANCE} frames (unmatched frames count as wrong).\n\n{table(cases)}\n\n"
            f"![paths](seqslam_paths.png)\n")
    write_text_atomic(out / "results.md", text)
    write_json_atomic(out / "results.json", jsonable(record))
    print(table(cases))
    return record


def cli(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder with summer/ and winter/")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--reference-matches", action="append", default=[], metavar="LABEL=FILE",
                    help="the C++ implementation's matches (CSV: query,source_frame,best_reference,valid)")
    args = ap.parse_args(argv)
    try:
        main(args.data, args.out, args.reference_matches)
    except CompareError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(cli())
