"""Real runs for PlaceMatch-v0: a VPR-Bench folder or a folder of run folders plus a truth file.

``gym.make("PlaceMatch-v0", dataset=PATH)`` accepts, besides a generated dataset, every
layout of :mod:`aligner.datasets`. The frames are brought once into the project's own
format in the cache (``<cache>/real/<name>-<hash>/``: PNG frames at the working size --
native when at most 320 wide, never enlarged -- plus ``poses.csv`` and ``run.json``), so
the map, observations, descriptors and render all read one consistent copy; the source
folder is only read. The hash covers the source's file names, sizes and modification
times and the truth file, so a changed source is a new copy.

Your own descriptors: ``dataset={"root": folder, "features": DIR or [test.npy, ref.npy, ...]}``
with ``descriptor="features"`` (see :mod:`aligner.features`: one ``(frames, D)`` float
array per run, the test's first, or a folder of ``<run>.npy``); they are stored with the
copy (L2-normalised) and serve as the map's and the observations' descriptors.

The truth is the dataset's own (:mod:`aligner.truth`): correct matches are those it names
(VPR-Bench lists, correspondence CSV within ±2 frames, positions within the env's
``tolerance_m``). The ``s`` column of the copy is a route coordinate for display and
summaries: for positions, the arc length along the first reference at the frame's
nearest reference frame (metres); for frame truth, the first reference's frame index.
"""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from aligner.datasets import DatasetRuns, open_dataset
from aligner.metrics import GroundTruth
from aligner.sequences import working_size
import placematch_io
from scenes.dataset import DATASET_FILE, POSE_FIELDS, RunWriter, write_json_atomic

#: bump when the layout of the converted copy changes
REAL_CACHE_VERSION = 1
#: the descriptor name that means "the run's own features.npy" (see the module docstring)
FEATURES = "features"
#: where a converted run keeps its given descriptors
FEATURES_FILE = "features.npy"


def is_real(path: Path) -> bool:
    """A folder that is not a generated dataset (its layout is then :mod:`aligner.datasets`')."""
    return Path(path).is_dir() and not (Path(path) / DATASET_FILE).is_file()


def _fingerprint(ds: DatasetRuns, features: Sequence[Path] = ()) -> dict[str, Any]:
    files: dict[str, Any] = {"features": [(str(f), f.stat().st_size, f.stat().st_mtime_ns) for f in features]}
    for name in [ds.test_name, *ds.names]:
        files[name] = [(p.name, p.stat().st_size, p.stat().st_mtime_ns) for p in ds.frames(name)]
    truth = [ds.truth_file, *ds.run_positions.values()]
    return {"version": REAL_CACHE_VERSION, "root": str(ds.root.resolve()), "layout": ds.layout, "files": files,
            "truth": [hashlib.sha256(Path(t).read_bytes()).hexdigest() for t in truth if t is not None]}


def route_coordinate(gt: GroundTruth, ref_lengths: Sequence[int]) -> tuple[np.ndarray, list[np.ndarray]]:
    """``s`` for the test and every reference (see the module docstring); NaN where unknown."""
    if gt.is_metric:
        from scipy.spatial import cKDTree

        r0 = gt.ref_pos[0]
        arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(r0, axis=0), axis=1))]
        tree = cKDTree(r0)

        def along(pos: np.ndarray) -> np.ndarray:
            return arc[tree.query(pos)[1]]

        return along(gt.test_pos), [arc] + [along(r) for r in gt.ref_pos[1:]]
    t = gt.true_frame[0].astype(np.float64)
    t[gt.true_frame[0] < 0] = np.nan
    return t, [np.arange(ref_lengths[0], dtype=np.float64)] + [np.full(n, np.nan) for n in ref_lengths[1:]]


def convert(source: DatasetRuns, gt: GroundTruth, *, features: Sequence[Any] = (), progress: bool = True) -> Path:
    """The cached copy of ``source`` in the project's format (made on first use, under a lock).

    ``features``: ``--features`` values (checked against every run's frame count first)."""
    import cv2
    from tqdm import tqdm

    from .scenario import _digest, _file_lock, cache_root

    from aligner.features import resolve_features

    from .scenario import normalise_rows

    runs = [source.test_name, *source.names]
    descs = resolve_features(features, [(n, len(source.frames(n))) for n in runs]) if features else None
    feature_files = _feature_files(features, runs)
    final = cache_root() / "real" / f"{source.root.name}-{_digest(_fingerprint(source, feature_files), 12)}"
    if (final / DATASET_FILE).is_file():
        return final
    with _file_lock(final.with_name(final.name + ".lock")):
        if (final / DATASET_FILE).is_file():
            return final
        partial = final.with_name(final.name + ".partial")
        shutil.rmtree(partial, ignore_errors=True)
        s_test, s_refs = route_coordinate(gt, [len(source.frames(n)) for n in source.names])
        xy_of = _positions(gt)
        sizes = {}
        for k, name in enumerate(runs):
            paths = source.frames(name)
            s = s_test if k == 0 else s_refs[k - 1]
            xy = xy_of(k, len(paths))
            poses = np.zeros((len(paths), len(POSE_FIELDS)))
            poses[:, 0] = np.arange(len(paths))
            poses[:, 1] = np.arange(len(paths))  # t: the frame index (no clock in the source)
            poses[:, 2] = s
            poses[:, 3:5] = xy
            meta = {"source": str(source.frames(name)[0].parent), "frames": [p.name for p in paths],
                    "condition": {"name": name}, "camera": {}, "layout": source.layout}
            with RunWriter(partial, name, meta) as w:
                size = None
                for p in tqdm(paths, desc=f"bringing in {name}", unit="frame", disable=not progress, leave=False):
                    im = cv2.imread(str(p), cv2.IMREAD_COLOR)
                    if im is None:
                        raise ValueError(f"frame {p} cannot be read as an image")
                    size = size or working_size(im.shape[1], im.shape[0])
                    w.add_frame(cv2.resize(im, size, interpolation=cv2.INTER_AREA)[..., ::-1]
                                if (im.shape[1], im.shape[0]) != size else im[..., ::-1])
                w.set_poses(poses)
                if descs is not None:
                    np.save(w.tmp / FEATURES_FILE, normalise_rows(descs[k]))
                sizes[name] = list(size)
        write_json_atomic(partial / DATASET_FILE, {
            "runs": runs, "test": source.test_name, "config": {"name": source.root.name},
            "real": {**source.describe(), "sizes": sizes}, "synchronised": False,
        })
        if final.exists():
            shutil.rmtree(final)
        os.replace(partial, final)
    return final


def _feature_files(features: Sequence[Any], runs: Sequence[str]) -> list[Path]:
    paths = [Path(f) for f in features]
    return [paths[0] / f"{n}.npy" for n in runs] if len(paths) == 1 and paths[0].is_dir() else paths


def _positions(gt: GroundTruth):
    def xy(k: int, n: int) -> np.ndarray:
        if not gt.is_metric:
            return np.full((n, 2), np.nan)
        pos = gt.test_pos if k == 0 else gt.ref_pos[k - 1]
        return pos[:, :2] if pos.shape[1] >= 2 else np.c_[pos[:, 0], np.zeros(n)]

    return xy


def open_real(dataset: Any, *, progress: bool = True) -> tuple[Path, dict[str, Any]]:
    """``dataset`` (a folder, or ``{"root": folder, "truth": file, "test_run": name}``) ->
    the cached copy and what :func:`truth_for` needs to rebuild the truth."""
    spec = dict(dataset) if isinstance(dataset, dict) else {"root": dataset}
    unknown = set(spec) - {"root", "truth", "test_run", "features"}
    if unknown or "root" not in spec:
        raise ValueError(f"dataset {dataset!r}: a folder, or a dict with 'root' and optional 'truth', 'test_run', "
                         "'features'")
    source = open_dataset(Path(spec["root"]).expanduser(), truth=spec.get("truth"), test_run=spec.get("test_run"))
    gt = source.ground_truth()
    feats = spec.get("features") or ()
    feats = [feats] if isinstance(feats, (str, Path)) else list(feats)
    return convert(source, gt, features=feats, progress=progress), spec


def run_features(run_path: Path) -> np.ndarray:
    """The given descriptors stored with a converted run (memory-mapped, read-only)."""
    f = Path(run_path) / FEATURES_FILE
    if not f.is_file():
        raise ValueError(f"descriptor {FEATURES!r}: run {Path(run_path).name} has no given features; make the env with "
                         "dataset={'root': ..., 'features': DIR or [test.npy, ref.npy, ...]}")
    return np.load(f, mmap_mode="r", allow_pickle=False)


def truth_for(spec: dict[str, Any], test: str, refs: Sequence[str], tolerance_m: float) -> GroundTruth:
    """The dataset's ground truth for one test run against the chosen references."""
    source = open_dataset(Path(spec["root"]).expanduser(), truth=spec.get("truth"), test_run=test, references=list(refs))
    return source.ground_truth(tolerance_m=tolerance_m)


def load_spec(dataset_root: Path) -> dict[str, Any] | None:
    """For a converted copy, where it came from (else None: a generated dataset)."""
    f = Path(dataset_root) / DATASET_FILE
    real = placematch_io.read_dataset_meta(dataset_root).get("real") if f.is_file() else None
    if not real:
        return None
    return {"root": real["root"], "truth": real.get("truth_file")}


__all__ = ["FEATURES", "run_features", "is_real", "open_real", "truth_for", "load_spec", "convert", "route_coordinate"]
