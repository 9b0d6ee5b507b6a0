"""Dataset adapters: the common public layouts -> one test run, N references and their truth.

``open_dataset(root)`` recognises, in this order:

- **generated** (``placematch generate``): ``dataset.json``, ``<run>/frames/``,
  ``<run>/poses.csv``; metric truth from the arc length ``s`` (read with json/csv only:
  ``aligner`` never imports ``scenes``, the on-disk format is the contract);
- **VPR-Bench**: ``query/``, ``ref/`` and ``ground_truth_new.npy`` (query i -> list of
  reference indices); test = ``query``, one reference ``ref``;
- **runs**: a folder of run folders (frames directly inside, or in ``<run>/frames/``)
  plus a truth file: given as ``truth=``, else ``correspondence.csv``, ``truth.csv`` or
  ``positions.csv`` in the folder, else a ``positions.csv`` inside every run folder;
  ``truth="synchronised"`` says frame j is the same place in every run (Nordland's
  seasons; equal lengths needed). The test run is ``test_run=``, else the run called
  ``test`` or ``query``, else the first in natural order.

Lengths may differ everywhere. Formats of the truth files: :mod:`aligner.truth`.
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

import placematch_io

from .metrics import GroundTruth
from .sequences import SequenceError, list_images
from .truth import (
    DEFAULT_TOLERANCE_FRAMES,
    DEFAULT_TOLERANCE_M,
    RunFrames,
    TruthFileError,
    load_truth,
    positions_truth,
    read_positions,
)

LAYOUTS = ("generated", "vpr-bench", "runs")
#: truth files looked for in a folder of runs, in this order
RUNS_TRUTH_FILES = ("correspondence.csv", "truth.csv", "positions.csv")
#: per-run positions file in a folder of runs
RUN_POSITIONS_FILE = "positions.csv"
#: ``truth=`` value meaning "frame j is frame j in every run"
SYNCHRONISED = "synchronised"
#: names taken as the test run when none is given
TEST_RUN_NAMES = ("test", "query")


class DatasetLayoutError(ValueError):
    """A dataset folder in no known layout, or inconsistent with its truth; the message names it."""


@dataclass
class DatasetRuns:
    """One dataset resolved: frame folders of the test and the references, and how to score them."""

    root: Path
    layout: str
    test_name: str
    test: Path
    names: list[str]
    references: list[Path]
    truth_file: Path | None = None
    run_positions: dict[str, Path] = field(default_factory=dict)
    arc_length: tuple[np.ndarray, list[np.ndarray]] | None = None
    synchronised: bool = False

    def frames(self, name: str) -> list[Path]:
        """The image files of a run (the test or a reference), in order."""
        folder = self.test if name == self.test_name else self.references[self.names.index(name)]
        return list_images(folder)

    def run_frames(self) -> tuple[RunFrames, list[RunFrames]]:
        """Names and frame files of the test and the references (what truth files are checked against)."""
        def rf(name: str) -> RunFrames:
            return RunFrames(name, tuple(p.name for p in self.frames(name)))

        return rf(self.test_name), [rf(n) for n in self.names]

    def ground_truth(self, tolerance: float | None = None, tolerance_m: float | None = None) -> GroundTruth:
        """The truth of this dataset; tolerances default per format (see :mod:`aligner.truth`)."""
        tol_m = DEFAULT_TOLERANCE_M if tolerance_m is None else float(tolerance_m)
        if self.arc_length is not None and self.truth_file is None:
            return GroundTruth.from_arclength(self.arc_length[0], self.arc_length[1], tol_m)
        test, refs = self.run_frames()
        if self.synchronised:
            bad = [f"{r.name}: {len(r)}" for r in refs if len(r) != len(test)]
            if bad:
                raise DatasetLayoutError(f"dataset {self.root}: synchronised truth needs one length, but the test "
                                         f"{test.name} has {len(test)} frames and {', '.join(bad)}")
            tol = DEFAULT_TOLERANCE_FRAMES if tolerance is None else float(tolerance)
            return GroundTruth.identity(len(test), len(refs), tol)
        if self.truth_file is not None:
            return load_truth(self.truth_file, test, refs, tolerance, tolerance_m)
        positions = {}
        for run, path in self.run_positions.items():
            positions.update(read_positions(path, [test, *refs], run_name=run))
        return positions_truth(positions, test, refs, tol_m)

    def describe(self) -> dict[str, object]:
        return {"root": str(self.root), "layout": self.layout, "test": self.test_name, "references": self.names,
                "truth_file": SYNCHRONISED if self.synchronised else (str(self.truth_file) if self.truth_file else None)}


def _frames_folder(run_dir: Path) -> Path:
    """A run's frames: ``<run>/frames/`` if present, else the run folder itself."""
    sub = run_dir / "frames"
    return sub if sub.is_dir() else run_dir


def _has_images(folder: Path) -> bool:
    try:
        list_images(folder)
        return True
    except SequenceError:
        return False


def detect_layout(root: str | Path) -> str:
    """Which of :data:`LAYOUTS` a folder is in; a :class:`DatasetLayoutError` saying what is missing otherwise."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetLayoutError(f"dataset folder {root} does not exist")
    if (root / "dataset.json").is_file():
        return "generated"
    if (root / "query").is_dir() and (root / "ref").is_dir() and (root / "ground_truth_new.npy").is_file():
        return "vpr-bench"  # without its truth file, query/ and ref/ are two run folders
    if sum(_has_images(_frames_folder(d)) for d in _run_dirs(root)) >= 2:
        return "runs"
    raise DatasetLayoutError(
        f"dataset folder {root} has no dataset.json (placematch generate), no query/ + ref/ (VPR-Bench) and not "
        "two or more run folders of frames (a folder of runs plus a truth file): it is in no known layout"
    )


def _run_dirs(root: Path) -> list[Path]:
    from .sequences import natural_key

    return sorted((d for d in root.iterdir() if d.is_dir() and not d.name.startswith(".")), key=lambda d: natural_key(d.name))


def open_dataset(
    root: str | Path,
    *,
    truth: str | Path | None = None,
    test_run: str | None = None,
    references: Sequence[str] | None = None,
) -> DatasetRuns:
    """Resolve a dataset folder (see the module docstring); every problem is raised here, named."""
    root = Path(root)
    layout = detect_layout(root)
    synchronised = isinstance(truth, str) and truth == SYNCHRONISED
    truth_path = Path(truth) if truth is not None and not synchronised else None
    if truth_path is not None and not truth_path.is_file():
        raise TruthFileError(f"truth file {truth_path} does not exist")
    if layout == "generated":
        ds = _generated(root)
    elif layout == "vpr-bench":
        gt = root / "ground_truth_new.npy"
        for sub in ("query", "ref"):
            if not _has_images(root / sub):
                raise DatasetLayoutError(f"VPR-Bench folder {root}: {sub}/ holds no images")
        ds = DatasetRuns(root, layout, "query", root / "query", ["ref"], [root / "ref"], gt)
    else:
        ds = _runs(root, truth_path, synchronised)
    if truth_path is not None:
        ds.truth_file = truth_path
    if synchronised:
        ds.truth_file, ds.run_positions, ds.arc_length, ds.synchronised = None, {}, None, True
    own_test = ds.test_name
    _select(ds, test_run, references)
    if truth_path is None and ds.truth_file is not None and ds.test_name != own_test:
        from .truth import detect_format

        # a frame-pair file found in the folder (correspondence CSV, VPR-Bench lists) pairs
        # the layout's own test run with the others: read for another test run it would
        # score against the wrong frames without a word (positions fit any run)
        if detect_format(ds.truth_file) in ("correspondence", "vprbench"):
            raise DatasetLayoutError(
                f"dataset {root}: {ds.truth_file.name} pairs the frames of test run {own_test!r} with the other "
                f"runs, so it cannot score test run {test_run!r}; give a truth file for {test_run!r} with "
                f"--truth FILE (or positions, or --truth {SYNCHRONISED})")
    return ds


def _select(ds: DatasetRuns, test_run: str | None, references: Sequence[str] | None) -> None:
    runs = [ds.test_name, *ds.names]
    folders = dict(zip(runs, [ds.test, *ds.references]))
    if test_run is not None:
        if test_run not in folders:
            raise DatasetLayoutError(f"test run {test_run!r} is not in dataset {ds.root}; runs: {runs}")
        ds.test_name, ds.test = test_run, folders[test_run]
    refs = [r for r in runs if r != ds.test_name] if references is None else list(references)
    bad = [r for r in refs if r not in folders or r == ds.test_name]
    if bad or not refs:
        raise DatasetLayoutError(f"references {bad or refs} are not reference runs of {ds.root}; runs: {runs}")
    if ds.arc_length is not None and (test_run is not None or references is not None):
        s = dict(zip(runs, [ds.arc_length[0], *ds.arc_length[1]]))
        ds.arc_length = (s[ds.test_name], [s[r] for r in refs])
    ds.names, ds.references = refs, [folders[r] for r in refs]


def _runs(root: Path, truth: Path | None, synchronised: bool = False) -> DatasetRuns:
    dirs = [d for d in _run_dirs(root) if _has_images(_frames_folder(d))]
    names = [d.name for d in dirs]
    test = next((n for n in TEST_RUN_NAMES if n in names), names[0])
    run_positions = {}
    if truth is None and not synchronised:
        truth = next((root / f for f in RUNS_TRUTH_FILES if (root / f).is_file()), None)
    if truth is None and not synchronised:
        run_positions = {d.name: d / RUN_POSITIONS_FILE for d in dirs if (d / RUN_POSITIONS_FILE).is_file()}
        if len(run_positions) != len(dirs):
            raise DatasetLayoutError(
                f"dataset folder {root}: no truth file ({', '.join(RUNS_TRUTH_FILES)}) and not every run folder "
                f"has a {RUN_POSITIONS_FILE}; give one with --truth FILE (or --truth {SYNCHRONISED} if frame j "
                "is the same place in every run)"
            )
    folders = [_frames_folder(d) for d in dirs]
    i = names.index(test)
    return DatasetRuns(root, "runs", test, folders[i], names[:i] + names[i + 1:], folders[:i] + folders[i + 1:],
                       truth, run_positions)


def _generated(root: Path) -> DatasetRuns:
    try:
        meta = placematch_io.read_dataset_meta(root)  # the one schema every reader checks
    except placematch_io.DatasetSchemaError as e:
        raise DatasetLayoutError(str(e)) from None
    runs, test = list(meta["runs"]), meta["test"]
    for r in runs:
        if (root / r).exists() and not placematch_io.inside(root, root / r):
            raise DatasetLayoutError(f"{root / 'dataset.json'}: run {r!r} is a link outside the dataset; not reading it")
    refs = [r for r in runs if r != test]
    if not refs:
        raise DatasetLayoutError(f"dataset {root}: only the test run {test!r}, no reference")
    # a converted real dataset (``real``) leaves s NaN where its source does not tell
    s = {r: _arc_length(root / r, unknown_ok="real" in meta) for r in runs}
    return DatasetRuns(root, "generated", test, root / test / "frames", refs, [root / r / "frames" for r in refs],
                       arc_length=(s[test], [s[r] for r in refs]))


def _arc_length(run_dir: Path, unknown_ok: bool = False) -> np.ndarray:
    info = run_dir / "run.json"
    try:
        record = json.loads(info.read_text(encoding="utf-8"))
        complete = isinstance(record, dict) and record.get("complete") is True
    except (OSError, ValueError):
        complete = False
    if not complete:
        raise DatasetLayoutError(f"run folder {run_dir} is not a complete run (no run.json marked complete)")
    poses = run_dir / "poses.csv"
    try:
        with open(poses, newline="") as f:
            rows = list(csv.DictReader(f))
        s = np.array([float(r["s"]) for r in rows])
    except (OSError, KeyError, ValueError, TypeError, UnicodeDecodeError, csv.Error) as e:
        raise DatasetLayoutError(f"poses file {poses} cannot be read (needs an 's' column): {e}") from None
    bad = np.flatnonzero(~(np.isfinite(s) | (unknown_ok & np.isnan(s))))
    if bad.size:
        raise DatasetLayoutError(f"poses file {poses}, line {int(bad[0]) + 2}: s is {rows[bad[0]]['s'].strip()!r}, "
                                 "not a finite number")
    n = len(list_images(run_dir / "frames"))
    if n != len(s):
        raise DatasetLayoutError(f"run {run_dir}: {n} frames but {len(s)} rows in poses.csv")
    return s


__all__ = ["LAYOUTS", "SYNCHRONISED", "DatasetLayoutError", "DatasetRuns", "detect_layout", "open_dataset",
           "DEFAULT_TOLERANCE_FRAMES", "DEFAULT_TOLERANCE_M"]
