"""localise many test runs against a map of reference runs, one task per test run

``placematch localise --map DIR [--map DIR ...] [--hold-out RUN] --test DIR [--test DIR ...]
--out DIR [--truth FILE|synchronised] [--workers N | --scheduler ADDRESS|local]`` aligns every test run against all the map's references, each
run as one task on the executor (:mod:`placematch_io.execution`: local processes by
default, or a Dask cluster), and writes:

- ``OUT/<test run>/``: what ``placematch align --test RUN --ref ... --out OUT/<test run>``
  writes with the same arguments (``matches.csv``, ``alignment.json``, ``surface.png``
  unless ``--no-plot``), byte for byte the same matches;
- ``OUT/summary.csv`` and ``OUT/summary.md``: one row per test run (frames, how many of its
  global best matches come from each reference, with ``--truth`` R@1, P@100R (paper) and
  AUC, the score's median and 5-95 %, seconds).

A *run* is a folder of frames, or a folder holding ``frames/`` (a generated run). Each ``--map``
is a folder of runs (every run in it is a reference; a generated dataset gives its
reference runs, not its test run), or one run. Each ``--test`` is one run or a folder of
runs (every run in it that is not in the map: so ``--map DS --test DS`` localises a
generated dataset's test run against its references); ``--hold-out RUN`` leaves a run out
of the map (``--map DS --hold-out day --test DS/day``: one run against the others, no
symlinked copy needed). The alignment arguments are
``align``'s. Every argument and every run is checked (exit code 2) before any image is
read; on a cluster every worker must see the folders at the same paths.
"""
from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

import placematch_io
from aligner.atomic import check_output_folder, write_text_atomic
from placematch_io import add_force_argument, output_path
from aligner.commands import align as align_cmd
from aligner.inputs import AlignError
from aligner.sequences import IMAGE_SUFFIXES
from placematch_io import execution

SUMMARY = ("summary.csv", "summary.md")
#: a generated dataset's manifest (plain JSON: aligner reads it without importing scenes)
DATASET_FILE = "dataset.json"


class LocaliseError(AlignError):
    """A bad ``--map`` / ``--test`` (named), before any work."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", required=True, type=Path, action="append",
                        help="folder of reference runs (each a folder of frames or holding frames/), or one run "
                             "(repeat: the map is every folder's runs)")
    parser.add_argument("--hold-out", action="append", default=[], metavar="RUN",
                        help="leave the run named RUN out of the map (repeat), e.g. to localise it against the others")
    parser.add_argument("--test", required=True, type=Path, action="append",
                        help="a test run, or a folder of test runs (repeat)")
    parser.add_argument("--truth", default=None,
                        help="ground truth to score every test run, as align takes it: a positions CSV (with a run "
                             "column), 'synchronised', or, for one test run, a correspondence CSV or VPR-Bench "
                             "ground_truth_new.npy; adds R@1, P@100R (paper) and AUC to the summary")
    parser.add_argument("--tolerance", type=float, default=None, help="frames, with --truth (as in align)")
    parser.add_argument("--tolerance-m", type=float, default=None, help="metres, with a positions --truth (as in align)")
    parser.add_argument("--out", required=True, type=output_path,
                        help="output folder: one subfolder per test run + summary (an existing one only if "
                             "placematch wrote it, or with --force)")
    add_force_argument(parser)
    align_cmd.add_alignment_arguments(parser)
    execution.add_arguments(parser, what="test runs")


# --------------------------------------------------------------------------- runs

def _has_images(folder: Path) -> bool:
    return folder.is_dir() and any(p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".")
                                   for p in folder.iterdir())


def _frames(folder: Path) -> Path | None:
    """The frames folder of a run (``folder`` or ``folder/frames``), or None if not a run."""
    if _has_images(folder / "frames"):
        return folder / "frames"
    if _has_images(folder):
        return folder
    return None


def find_runs(folder: Path, flag: str, *, references_only: bool = False) -> list[Path]:
    """The runs' frames folders in ``folder``: itself if it is a run, else its run subfolders
    by name (a generated dataset's, in its own order: all, or its references only)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise LocaliseError(f"{flag} {folder}: {'does not exist' if not folder.exists() else 'is not a folder'}")
    one = _frames(folder)
    if one is not None:
        return [one]
    manifest = folder / DATASET_FILE
    if manifest.is_file():
        try:
            meta = placematch_io.read_dataset_meta(folder)  # the one schema every reader checks
        except placematch_io.DatasetSchemaError as e:
            raise LocaliseError(f"{flag} {folder}: {e}") from None
        names = [r for r in meta["runs"] if not (references_only and r == meta["test"])]
        outside = [n for n in names if (folder / n).exists() and not placematch_io.inside(folder, folder / n)]
        if outside:
            raise LocaliseError(f"{flag} {folder}: run {outside[0]!r} is a link outside the dataset; not reading it")
    else:
        names = sorted(p.name for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    runs = [f for f in (_frames(folder / n) for n in names) if f is not None]
    if not runs:
        raise LocaliseError(f"{flag} {folder}: no run in it (a run is a folder of frames, or holds frames/)")
    return runs


def map_runs(maps: Sequence[Path], hold_out: Sequence[str] = ()) -> list[Path]:
    """The references of every ``--map`` (each run once, in order), less the ``--hold-out`` runs."""
    refs: list[Path] = []
    seen: set[str] = set()
    for m in maps:
        for r in find_runs(m, "--map", references_only=True):
            if os.path.realpath(r) not in seen:
                seen.add(os.path.realpath(r))
                refs.append(r)
    names = [align_cmd.display_name(r) for r in refs]
    unknown = sorted(set(hold_out) - set(names))
    if unknown:
        raise LocaliseError(f"--hold-out {unknown[0]!r} is not a run of the map; its runs: {names}")
    kept = [r for r, n in zip(refs, names) if n not in set(hold_out)]
    if not kept:
        raise LocaliseError(f"--hold-out leaves no reference in the map (its runs: {names})")
    return kept


def test_runs(tests: Sequence[Path], refs: Sequence[Path]) -> list[Path]:
    """Every ``--test``'s runs, without the map's own runs; each run once, names distinct."""
    ref_ids = {os.path.realpath(r) for r in refs}
    out: list[Path] = []
    seen: set[str] = set()
    for t in tests:
        runs = find_runs(t, "--test")
        own = [r for r in runs if os.path.realpath(r) not in ref_ids]
        if not own:
            raise LocaliseError(f"--test {t}: every run in it is a --map reference; nothing to localise")
        for r in own if len(runs) > 1 else runs:  # one run given explicitly: aligned even if it is in the map
            if os.path.realpath(r) in seen:
                continue
            seen.add(os.path.realpath(r))
            out.append(r)
    names = [align_cmd.display_name(r) for r in out]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise LocaliseError(f"--test: two test runs are named {dup[0]!r} (their outputs would share OUT/{dup[0]}); "
                            "rename one or localise them separately")
    if set(names) & set(SUMMARY):
        raise LocaliseError(f"--test: a test run may not be named like the summary files {SUMMARY}")
    return out


# --------------------------------------------------------------------------- the task

def localise_run(task: tuple[dict[str, Any], str, list[str], str]) -> dict[str, Any]:
    """One test run against the map: ``align``'s outputs in its folder, and its summary row."""
    conf, test, refs, out = task
    result = align_cmd.main(conf, Path(test), [Path(r) for r in refs], Path(out))
    names = [align_cmd.display_name(Path(r)) for r in refs]
    counts = np.bincount(result.best_ref[result.best_ref >= 0], minlength=len(refs))
    finite = result.score[np.isfinite(result.score)]
    lo, med, hi = np.percentile(finite, [5, 50, 95]) if finite.size else (np.nan, np.nan, np.nan)
    row: dict[str, Any] = {"test": align_cmd.display_name(Path(test)), "frames": int(result.num_queries),
                           "matched": int((result.best_frame >= 0).sum())}
    row.update({f"best from {n}": int(c) for n, c in zip(names, counts)})
    sc = result.info.get("scores")
    if sc:
        from aligner.metrics import METRIC_LABELS

        # compare's names and definitions (aligner.metrics)
        row.update({METRIC_LABELS[k]: float(sc[k]) for k in ("recall@1", "p_at_100r_paper", "auc")})
    row.update({"score median": float(med), "score p5": float(lo), "score p95": float(hi),
                "seconds": float(result.info["seconds"].get("total", np.nan)),
                "matches": f"{Path(out).name}/matches.csv"})
    return row


def summary_tables(rows: list[dict[str, Any]]) -> tuple[str, str]:
    """``summary.csv`` and ``summary.md`` text (columns in the rows' order)."""
    import csv
    import io

    cols = list(rows[0])
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)
    for r in rows:
        w.writerow([f"{r[c]:.6g}" if isinstance(r[c], float) else r[c] for c in cols])
    md = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    md += ["| " + " | ".join(f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |"
           for r in rows]
    return buf.getvalue(), "\n".join(md) + "\n"


# --------------------------------------------------------------------------- the command

def _check_truth(truth: str | None, n_tests: int) -> str | Path | None:
    """``--truth`` as align takes it; a file that pairs one test run's frames is refused for several."""
    if truth is None:
        return None
    from aligner.datasets import SYNCHRONISED

    if truth == SYNCHRONISED:
        return truth
    path = Path(truth)
    if not path.is_file():
        raise LocaliseError(f"--truth {truth} does not exist (a truth file, or '{SYNCHRONISED}')")
    from aligner.truth import detect_format

    fmt = detect_format(path)
    if fmt in ("correspondence", "vprbench") and n_tests > 1:
        raise LocaliseError(f"--truth {path}: a {fmt} file pairs the frames of one test run, but {n_tests} test runs "
                            "are localised; give positions (a run column) or localise one test run")
    return path


def run(args: argparse.Namespace) -> int:
    executor = execution.Executor.from_args(args)
    refs = map_runs(args.map, args.hold_out)
    tests = test_runs(args.test, refs)
    names = [align_cmd.display_name(t) for t in tests]
    inputs = [("--map", m) for m in args.map] + [("--test", t) for t in args.test]
    check_output_folder(args.out, "--out", ("summary.csv", "summary.md", *names), args.force, inputs)
    truth = _check_truth(args.truth, len(tests))
    tasks = []
    for t in tests:
        out = Path(args.out) / align_cmd.display_name(t)
        ns = argparse.Namespace(**{**vars(args), "test": t, "ref": list(refs), "out": out, "features": [],
                                   "truth": truth, "graph": False})
        try:
            conf = align_cmd.conf_from_args(ns)  # align's own checks, for every run before any work
        except AlignError as e:
            raise LocaliseError(f"test run {t}: {e}") from None
        # absolute: a cluster's workers need not share this process's working folder
        tasks.append((conf, str(t.absolute()), [str(r.absolute()) for r in refs], str(out.absolute())))
    with executor:
        rows = executor.map(localise_run, tasks, desc="localise", unit="run", progress=True)
    csv_text, md = summary_tables(rows)
    # each run's folder is already in place, written whole by align; the summary (each file
    # whole) only once every run has reported
    write_text_atomic(Path(args.out) / "summary.csv", csv_text)
    write_text_atomic(Path(args.out) / "summary.md", md)
    # the manifest that lets the next localise replace these (each run folder holds its own)
    out = Path(args.out)
    files = {n: placematch_io.file_record(out / n) for n in ("summary.csv", "summary.md")}
    files.update({n: {"folder": True, "size": 0, "sha256": ""} for n in names})
    placematch_io.write_manifest(out, {**(placematch_io.read_manifest(out) or {}), **files})
    print(md, end="")
    print(f"localised {len(rows)} test run(s) against {len(refs)} reference(s) on the {executor.describe()}; "
          f"wrote {Path(args.out) / 'summary.csv'}")
    return 0
