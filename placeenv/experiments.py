"""The controlled experiments' shared machinery: scenario -> descriptors -> matchers -> metric rows.

``placeenv`` is the package allowed to import both :mod:`scenes` and :mod:`aligner`, so the
pipeline the ``scripts/ablate_*.py`` and ``scripts/experiment_*.py`` share lives here:

1. **Scenario** (:func:`scenario_dataset`): a :mod:`scenes` preset rendered with a seed at a
   frame size, cached on disk. Without overrides it is exactly
   :func:`placeenv.scenario.ensure_scenario`'s entry (shared with the environment and the
   demo); with overrides (fewer frames, other runs, ...) it gets its own cache entry keyed
   by the full generator configuration.
2. **Features** (:func:`run_features`): one descriptor row per frame of a run, cached as
   ``.npy`` (keyed by the run's content and the feature's full specification). A feature is
   a registered extractor plus an optional *transform* that makes it usable with the
   paper's cosine cost (eq. 1): ``"bits"`` unpacks a binary descriptor to +-1 (then
   ``cos = 1 - 2 Hamming / D``, a monotone function of the Hamming distance), ``"centre"``
   removes SeqSLAM's 127 offset (its thumbnails are ``127 + z``, whose cosines are all ~1).
3. **Setup** (:func:`make_setup`): one test run against chosen references, described, with
   metric ground truth from arc length (:meth:`aligner.metrics.GroundTruth.from_arclength`,
   tolerance in metres).
4. **Matchers**: :func:`run_maxflow` (cost volume -> :func:`aligner.align.align_costs`, with
   optional seeded cost noise) and :func:`run_baseline` (SeqSLAM, ABLE-M, nearest, random on
   cached features).
5. **Metrics** (:func:`evaluate`): :func:`aligner.metrics.summary` plus the paper's own
   precision at 100 % recall (:func:`paper_precision_at_full_recall`, see there) and the
   Table I errors at thresholds scaled to the route.

Parallel settings go through :func:`run_parallel` (processes, the shared data sent once per
worker); :func:`experiment_cli` is the common ``--conf/--out/--workers`` front end.
"""
from __future__ import annotations

import argparse
import copy
import csv
import fcntl
import hashlib
import io
import json
import math
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from aligner import atomic
from aligner.align import Alignment, align_costs
from aligner.atomic import atomic_path, write_text_atomic
from aligner.costs import OUTSIDE_COST, cost_volume
from aligner.matches import Matches
from aligner.metrics import ERROR_THRESHOLDS_M, GroundTruth, accepted_mask, localisation_errors, summary
from aligner.network import build_network, labelling_energy
from scenes.dataset import DATASET_FILE, POSES_FILE, Dataset, Run, load_dataset

#: bump when the layout of the feature cache changes
FEATURE_CACHE_VERSION = 1
#: transforms a feature may apply to its extractor's output (see the module docstring)
TRANSFORMS = (None, "bits", "centre")


class ExperimentError(ValueError):
    """A bad experiment configuration or input; the message names it."""


# --------------------------------------------------------------------------- scenarios

#: The scenarios the experiments run on, by scale. "quick" ones are the presets shrunk to
#: test size (96x72, a few hundred metres: seconds to render); "report" ones are the presets
#: at full length at 128x96 (HOG then has the paper's ~32 cells across). Tolerances follow
#: the paper's, in frames: Nordland +-1 image (2.5 m per frame -> 3 m), Gardens Point +-3
#: images and St Lucia's 15 m at ~5 m per frame (~3 frames -> 6 m at our ~2 m per frame).
SCENARIOS: dict[str, dict[str, dict[str, Any]]] = {
    "quick": {
        # IIIT-H-like stop-and-go, 200 m, references noon (near the test's condition) and winter (far)
        "iiith-like": {
            "preset": "iiith-like", "seed": 0, "size": [96, 72], "tolerance_m": 6.0,
            "overrides": {"route": {"length": 200.0}, "speed": {"stops_per_km": 6.0},
                          "runs": {"morning": None, "dusk": None,
                                   "winter": {"condition": {"preset": "winter", "dynamic_seed": 5},
                                              "camera": {"jitter_seed": 5}}}},
        },
        # the same street with all four times of day and a night run: four references
        "iiith-like-4refs": {
            "preset": "iiith-like", "seed": 0, "size": [96, 72], "tolerance_m": 6.0,
            "overrides": {"route": {"length": 200.0}, "speed": {"stops_per_km": 6.0},
                          "runs": {"night": {"condition": {"preset": "night", "dynamic_seed": 5},
                                             "camera": {"jitter_seed": 5}}}},
        },
        "nordland-like": {"preset": "nordland-like", "seed": 0, "size": [96, 72], "tolerance_m": 3.0,
                          "overrides": {"route": {"length": 300.0}}},
    },
    "report": {
        "nordland-like": {"preset": "nordland-like", "seed": 0, "size": [128, 96], "tolerance_m": 3.0},
        "iiith-like": {"preset": "iiith-like", "seed": 0, "size": [128, 96], "tolerance_m": 6.0},
        # St Lucia-like with a sixth run (mid-morning), so the test has five references as in Fig. 7b
        "stlucia-like": {
            "preset": "stlucia-like", "seed": 0, "size": [128, 96], "tolerance_m": 6.0,
            "references": ["0845", "1000", "1100", "1210", "1410"],
            "overrides": {"runs": {"1100": {"condition": {"preset": "day", "sun_elevation_deg": 50.0,
                                                          "sun_azimuth_deg": 140.0, "dynamic_seed": 6},
                                            "camera": {"jitter_seed": 6}}}},
        },
    },
}


def scenarios(scale: str, *names: str) -> dict[str, dict[str, Any]]:
    """Deep copies of named entries of :data:`SCENARIOS` (for the scripts' configurations)."""
    return {n: copy.deepcopy(SCENARIOS[scale][n]) for n in names}


def _digest(data: Any, n: int = 12) -> str:
    blob = json.dumps(data, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:n]


def check_scenario(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """A scenario spec ``{"preset", "seed", "size", "overrides"}`` checked and completed.

    Raises:
        ExperimentError: unknown keys or preset, bad seed or size (before anything renders).
    """
    if not isinstance(scenario, Mapping):
        raise ExperimentError(f"scenario must be a dict with a 'preset', got {scenario!r}")
    known = {"preset", "seed", "size", "overrides", "dataset"}
    unknown = set(scenario) - known
    if unknown:
        raise ExperimentError(f"scenario: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
    out = {"preset": None, "seed": 0, "size": None, "overrides": {}, "dataset": None, **copy.deepcopy(dict(scenario))}
    if out["dataset"] is not None:
        if out["preset"] is not None:
            raise ExperimentError("scenario: give either 'dataset' (a folder) or 'preset', not both")
        if not (Path(out["dataset"]) / DATASET_FILE).is_file():
            raise ExperimentError(f"scenario: dataset folder {out['dataset']} has no {DATASET_FILE}")
        return out
    from placeenv.scenario import ScenarioError, scenario_config

    seed = out["seed"]
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ExperimentError(f"scenario: seed must be an integer, got {seed!r}")
    if not isinstance(out["overrides"], Mapping):
        raise ExperimentError(f"scenario: overrides must be a dict, got {out['overrides']!r}")
    try:
        scenario_config(out["preset"], int(seed), out["size"])  # validates preset and size
    except ScenarioError as e:
        raise ExperimentError(f"scenario: {e}") from None
    return out


def scenario_generator_config(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """The full :mod:`scenes` generator configuration of a scenario spec."""
    from placeenv.scenario import scenario_config
    from scenes import presets

    s = check_scenario(scenario)
    if not s["overrides"]:
        return scenario_config(s["preset"], int(s["seed"]), s["size"])
    base = scenario_config(s["preset"], int(s["seed"]), s["size"])
    # the preset's own merge rules apply to the overrides; seed and size as ensure_scenario sets them
    extra = {k: base[k] for k in ("seed", "size") if k in base}
    return presets.get_preset(s["preset"], {**copy.deepcopy(dict(s["overrides"])), **extra})


def scenario_path(scenario: Mapping[str, Any]) -> Path:
    """The folder a scenario's dataset is (or will be) in, without generating anything."""
    s = check_scenario(scenario)
    if s["dataset"] is not None:
        return Path(s["dataset"])
    from placeenv.scenario import cache_root, scenario_dir

    if not s["overrides"]:
        return scenario_dir(s["preset"], int(s["seed"]), s["size"])
    conf = scenario_generator_config(s)
    return cache_root() / "experiments" / "scenarios" / f"{s['preset']}-seed{int(s['seed'])}-{_digest(conf)}"


def is_rendered(scenario: Mapping[str, Any]) -> bool:
    """The scenario's dataset is complete on disk (nothing to render)."""
    return (scenario_path(scenario) / DATASET_FILE).is_file()


def scenario_dataset(scenario: Mapping[str, Any], *, workers: int | None = None, progress: bool = True) -> Dataset:
    """The dataset of a scenario spec, generated into the cache on first use.

    ``{"dataset": folder}`` loads a ready dataset instead (e.g. one written by hand).
    """
    s = check_scenario(scenario)
    if s["dataset"] is not None:
        return load_dataset(Path(s["dataset"]))
    from placeenv.scenario import ensure_scenario

    if not s["overrides"]:
        return load_dataset(ensure_scenario(s["preset"], int(s["seed"]), s["size"], progress=progress))
    conf = scenario_generator_config(s)
    final = scenario_path(s)
    if not (final / DATASET_FILE).is_file():
        final.parent.mkdir(parents=True, exist_ok=True)
        with open(final.with_name(final.name + ".lock"), "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # one process renders, the others wait and reuse it
            try:
                if not (final / DATASET_FILE).is_file():
                    from scenes.generate import main as generate

                    partial = final.with_name(final.name + ".partial")  # resumable: runs are atomic
                    out = Path(generate(conf, partial, workers=workers, progress=progress))
                    if not (out / DATASET_FILE).is_file():
                        raise ExperimentError(f"scenario {s['preset']!r}: the generator wrote no {DATASET_FILE}")
                    if final.exists():
                        shutil.rmtree(final)
                    os.replace(out, final)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
    return load_dataset(final)


# --------------------------------------------------------------------------- features


def feature_spec(feature: str | Mapping[str, Any]) -> dict[str, Any]:
    """``"hog"`` or ``{"extractor": ..., "conf": ..., "transform": ...}`` as a full spec.

    A string names a registered extractor; ``"<extractor>+bits"`` / ``"<extractor>+centre"``
    add a transform. The spec's ``name`` is its label in tables.
    """
    from aligner.descriptors import available, get_extractor

    if isinstance(feature, str):
        name, _, transform = feature.partition("+")
        spec = {"name": feature, "extractor": name, "conf": None, "transform": transform or None}
    elif isinstance(feature, Mapping):
        unknown = set(feature) - {"name", "extractor", "conf", "transform"}
        if unknown or "extractor" not in feature:
            raise ExperimentError(f"feature {dict(feature)!r}: needs 'extractor'; unknown key(s) {sorted(unknown)}")
        spec = {"conf": None, "transform": None, **copy.deepcopy(dict(feature))}
        spec.setdefault("name", spec["extractor"] + (f"+{spec['transform']}" if spec["transform"] else ""))
    else:
        raise ExperimentError(f"feature must be a name or a dict, got {feature!r}")
    if spec["extractor"] not in available():
        raise ExperimentError(f"feature {spec['name']!r}: unknown extractor {spec['extractor']!r}; available: {available()}")
    if spec["transform"] not in TRANSFORMS:
        raise ExperimentError(f"feature {spec['name']!r}: unknown transform {spec['transform']!r}; choose from {TRANSFORMS}")
    try:
        ext = get_extractor(spec["extractor"], spec["conf"])
    except ValueError as e:
        raise ExperimentError(f"feature {spec['name']!r}: {e}") from None
    if spec["transform"] == "bits" and not ext.binary:
        raise ExperimentError(f"feature {spec['name']!r}: 'bits' needs a binary extractor, {spec['extractor']!r} is not")
    spec["conf"] = dict(ext.conf)
    return spec


def is_float_feature(spec: Mapping[str, Any]) -> bool:
    """The feature gives float rows the cosine cost can take (binary ones need ``+bits``)."""
    from aligner.descriptors import get_extractor

    return spec["transform"] == "bits" or not get_extractor(spec["extractor"], spec["conf"]).binary


def _transform(x: np.ndarray, transform: str | None) -> np.ndarray:
    if transform is None:
        return x
    if transform == "bits":
        return (np.unpackbits(np.asarray(x, dtype=np.uint8), axis=1).astype(np.float32) * 2.0 - 1.0)
    if transform == "centre":
        return np.asarray(x, dtype=np.float32) - 127.0
    raise ExperimentError(f"unknown transform {transform!r}")


def _save_npy_atomic(path: Path, array: np.ndarray) -> None:
    with atomic_path(path, ".tmp") as tmp, open(tmp, "wb") as f:
        np.save(f, array)


def feature_cache_key(run: Run, spec: Mapping[str, Any]) -> dict[str, Any]:
    """Everything a run's cached features depend on."""
    return {
        "version": FEATURE_CACHE_VERSION,
        "run_path": str(run.path.resolve()),
        "run": run.meta,
        "poses_sha256": hashlib.sha256((run.path / POSES_FILE).read_bytes()).hexdigest(),
        "feature": dict(spec),
    }


def run_features(run: Run, feature: str | Mapping[str, Any] = "hog", *, cache: bool = True,
                 progress: bool = False, chunk: int = 64) -> np.ndarray:
    """``(n, D)`` features of a run's frames (raw extractor output, then the transform), cached.

    Rows are *not* normalised: SeqSLAM's SAD and ABLE-M's Hamming need the raw values, and
    the cosine cost normalises by itself.
    """
    from aligner.descriptors import get_extractor
    from placeenv.scenario import cache_root
    from tqdm import tqdm

    spec = feature_spec(feature)
    key = feature_cache_key(run, spec)
    path = cache_root() / "experiments" / "features" / f"{run.name}-{spec['extractor']}-{_digest(key, 16)}.npy"
    if cache and path.is_file():
        try:
            arr = np.load(path)
            if len(arr) == len(run):
                return arr
        except (OSError, ValueError):
            pass  # a damaged entry is recomputed
    ext = get_extractor(spec["extractor"], spec["conf"])
    colour = bool(getattr(ext, "needs_colour", False))
    paths = run.frame_paths()
    out = []
    import cv2

    with tqdm(total=len(paths), desc=f"{spec['name']} {run.name}", unit="frame", disable=not progress, leave=False) as bar:
        for a in range(0, len(paths), chunk):
            ims = []
            for p in paths[a : a + chunk]:
                im = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if im is None:
                    raise ExperimentError(f"frame {p} cannot be read")
                # one grey conversion for every feature (placeenv.scenario.to_gray's weights)
                ims.append(im[..., ::-1] if colour else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY))
            out.append(ext(np.stack(ims)))
            bar.update(len(ims))
    arr = _transform(np.concatenate(out), spec["transform"])
    if cache:
        _save_npy_atomic(path, arr)
    return arr


# --------------------------------------------------------------------------- setups


@dataclass(frozen=True)
class Setup:
    """One test run against N references, described, with metric ground truth.

    Attributes:
        label: a name for tables ("iiith-like seed 0").
        root: the dataset folder.
        test, references: run names.
        conditions: run name -> its condition (from ``run.json``), for tables.
        feature: the feature spec the descriptors come from.
        test_desc, ref_descs: ``(m, D)`` and N x ``(m_i, D)`` features.
        test_s, ref_s: arc length (m) of every frame.
        gt: metric ground truth (nearest frame in s; correct within ``gt.tolerance`` m).
        metres_per_frame: median distance between consecutive test frames (route scale).
    """

    label: str
    root: Path
    test: str
    references: tuple[str, ...]
    conditions: dict[str, Any]
    feature: dict[str, Any]
    test_desc: np.ndarray
    ref_descs: tuple[np.ndarray, ...]
    test_s: np.ndarray
    ref_s: tuple[np.ndarray, ...]
    gt: GroundTruth
    metres_per_frame: float = float("nan")

    @property
    def m(self) -> int:
        return len(self.test_desc)

    @property
    def num_references(self) -> int:
        return len(self.references)

    @property
    def ref_lengths(self) -> tuple[int, ...]:
        return tuple(len(d) for d in self.ref_descs)

    def subset(self, refs: Sequence[int]) -> "Setup":
        """The same test against some of the references only (in the given order)."""
        refs = [int(i) for i in refs]
        if not refs or any(not 0 <= i < self.num_references for i in refs):
            raise ExperimentError(f"{self.label}: reference subset {refs} is empty or out of range (N = {self.num_references})")
        return replace(
            self,
            references=tuple(self.references[i] for i in refs),
            ref_descs=tuple(self.ref_descs[i] for i in refs),
            ref_s=tuple(self.ref_s[i] for i in refs),
            gt=self.gt.subset(refs),
        )

    def with_feature(self, test_desc: np.ndarray, ref_descs: Sequence[np.ndarray], feature: Mapping[str, Any]) -> "Setup":
        """The same runs described by another feature."""
        return replace(self, test_desc=test_desc, ref_descs=tuple(ref_descs), feature=dict(feature))


def condition_name(run: Run) -> str:
    """The name of a run's condition (``run.json`` stores the resolved condition dict)."""
    c = run.meta.get("condition")
    if isinstance(c, Mapping):
        return str(c.get("name") or c.get("preset") or c.get("time") or "?")
    return str(c)


def make_setup(
    dataset: Dataset,
    *,
    test: str | None = None,
    references: Sequence[str] | None = None,
    feature: str | Mapping[str, Any] = "hog",
    tolerance_m: float,
    label: str | None = None,
    progress: bool = True,
) -> Setup:
    """Describe the test run and the references of a dataset and build the ground truth.

    Args:
        test: the test run (default the dataset's).
        references: reference runs in order (default every run but the test).
        feature: see :func:`feature_spec`.
        tolerance_m: a match is correct when its arc length is within this many metres.
    """
    test = test or dataset.test
    refs = list(references) if references is not None else dataset.references
    names = [test, *refs]
    missing = [n for n in names if n not in dataset.runs]
    if missing:
        raise ExperimentError(f"dataset {dataset.root}: no run(s) {missing}; runs: {list(dataset.runs)}")
    if test in refs:
        raise ExperimentError(f"run {test!r} is both the test and a reference")
    if not refs:
        raise ExperimentError("no reference runs")
    if not (isinstance(tolerance_m, (int, float)) and math.isfinite(tolerance_m) and tolerance_m >= 0):
        raise ExperimentError(f"tolerance_m must be a finite number >= 0, got {tolerance_m!r}")
    spec = feature_spec(feature)
    descs = [run_features(dataset[n], spec, progress=progress) for n in names]
    s = [np.asarray(dataset[n].s, dtype=np.float64) for n in names]
    gt = GroundTruth.from_arclength(s[0], s[1:], float(tolerance_m))
    step = np.abs(np.diff(s[0]))
    return Setup(
        label=label or dataset.root.name,
        root=dataset.root,
        test=test,
        references=tuple(refs),
        conditions={n: condition_name(dataset[n]) for n in names},
        feature=spec,
        test_desc=descs[0],
        ref_descs=tuple(descs[1:]),
        test_s=s[0],
        ref_s=tuple(s[1:]),
        gt=gt,
        metres_per_frame=float(np.median(step[step > 0])) if (step > 0).any() else float("nan"),
    )


#: keys of an experiment's scenario entry besides the scenario spec's
SETUP_KEYS = ("test", "references", "tolerance_m", "label", "feature")


def split_entry(entry: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """An experiment's scenario entry -> (scenario spec, setup options)."""
    entry = dict(entry)
    return {k: v for k, v in entry.items() if k not in SETUP_KEYS}, {k: entry[k] for k in SETUP_KEYS if k in entry}


def check_entries(entries: Mapping[str, Mapping[str, Any]], tolerance_m: Any = None) -> None:
    """Validate every scenario entry of an experiment (before anything renders)."""
    if not entries:
        raise ExperimentError("the configuration names no scenarios")
    for name, entry in entries.items():
        spec, opts = split_entry(entry)
        try:
            check_scenario(spec)
            if "feature" in opts:
                feature_spec(opts["feature"])
        except ExperimentError as e:
            raise ExperimentError(f"scenario {name!r}: {e}") from None
        tol = opts.get("tolerance_m", tolerance_m)
        if not isinstance(tol, (int, float)) or isinstance(tol, bool) or not math.isfinite(tol) or tol < 0:
            raise ExperimentError(f"scenario {name!r}: tolerance_m must be a number >= 0, got {tol!r}")


def prepare_setups(
    entries: Mapping[str, Mapping[str, Any]],
    *,
    feature: str | Mapping[str, Any] = "hog",
    tolerance_m: float | None = None,
    workers: int | None = None,
    progress: bool = True,
) -> dict[str, Setup]:
    """Generate (or reuse) every scenario of an experiment and describe it: name -> :class:`Setup`.

    An entry is a scenario spec (:func:`check_scenario`) plus optional ``test``,
    ``references``, ``tolerance_m`` (default ``tolerance_m``), ``feature`` (default
    ``feature``) and ``label``.
    """
    check_entries(entries, tolerance_m)
    out = {}
    for name, entry in entries.items():
        spec, opts = split_entry(entry)
        ds = scenario_dataset(spec, workers=workers, progress=progress)
        out[name] = make_setup(
            ds, test=opts.get("test"), references=opts.get("references"), feature=opts.get("feature", feature),
            tolerance_m=float(opts.get("tolerance_m", tolerance_m)), label=opts.get("label", name), progress=progress,
        )
    return out


def describe_setup(setup: Setup) -> dict[str, Any]:
    """JSON-friendly facts of a setup for the results (runs, conditions, sizes, drift)."""
    return {
        "label": setup.label, "dataset": str(setup.root), "test": setup.test, "references": list(setup.references),
        "conditions": setup.conditions, "test_frames": setup.m, "reference_frames": list(setup.ref_lengths),
        "feature": setup.feature["name"], "tolerance_m": setup.gt.tolerance,
        "metres_per_frame": setup.metres_per_frame, "true_drift_frames": true_drift(setup.gt),
        "covering_k_max": covering_k_max(setup.gt),
        "with_true_match": int(setup.gt.has_true_match().sum()),
    }


# --------------------------------------------------------------------------- ground-truth facts


def required_shift(gt: GroundTruth) -> np.ndarray:
    """``(N, m)`` the smallest ``|f - j|`` over reference frames ``f`` that are correct for test frame ``j``.

    ``-1`` where reference ``i`` holds no correct frame for ``j``. A window ``|k| <= k_max``
    can contain a correct match exactly where ``0 <= required_shift <= k_max``.
    """
    if not gt.is_metric:
        raise ExperimentError("required_shift needs metric ground truth")
    N, m = gt.true_frame.shape
    out = np.full((N, m), -1, dtype=np.int64)
    j = np.arange(m)
    for i, r in enumerate(gt.ref_pos):
        d = np.linalg.norm(r[None, :, :] - gt.test_pos[:, None, :], axis=2)  # (m, m_i)
        ok = d <= gt.tolerance
        dist = np.abs(np.arange(len(r))[None, :] - j[:, None])
        best = np.where(ok, dist, np.iinfo(np.int64).max).min(axis=1)
        out[i] = np.where(ok.any(axis=1), best, -1)
    return out


def true_drift(gt: GroundTruth) -> int:
    """The paper's "sync" in frames: ``max |true frame - j|`` over references and test frames.

    The true frame is the reference frame nearest in arc length; test frames whose nearest
    reference frame is beyond the tolerance (off the reference's route) are left out.
    """
    mask = gt.true_match_mask()
    d = np.abs(gt.true_frame - np.arange(gt.num_queries)[None, :])
    return int(d[mask].max()) if mask.any() else 0


def covering_k_max(gt: GroundTruth) -> int:
    """The smallest ``k_max`` whose window holds a correct frame in *every* reference, for every query.

    Per reference ``i`` and test frame ``j`` with a correct frame in ``i``, the nearest correct
    frame is ``required_shift[i, j]`` away; the window must cover the largest of these. (A
    smaller window may still hold a correct frame in *some* reference -- see
    :func:`window_coverage` -- but the aligner picks the cheapest reference, not the right one.)
    """
    req = required_shift(gt)
    return int(req.max()) if (req >= 0).any() else 0


def window_coverage(gt: GroundTruth, k_max: int) -> float:
    """Fraction of the queries with a true match that have a correct frame within ``+-k_max`` in some reference.

    The ceiling of the max-flow aligner's R@1 (and of the paper's P@100R) at this ``k_max``.
    """
    req = required_shift(gt)
    has = (req >= 0).any(axis=0)
    reach = ((req >= 0) & (req <= int(k_max))).any(axis=0)
    return float(reach[has].mean()) if has.any() else 0.0


# --------------------------------------------------------------------------- synthetic runs


def synthetic_runs(num_runs: int, m: int, dim: int, *, seed: int = 0, stop_frames: int = 20,
                   swing: float = 0.3) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """``num_runs`` descriptor sequences of one route, made like real ones, without rendering.

    A smooth non-negative "world" (a random walk in ``dim`` dimensions, one row per metre)
    is sampled by every run along its own speed profile -- a slow swing of +-``swing`` of
    the mean speed and, for every other run, a stop of ``stop_frames`` frames -- then scaled
    by a per-run gain and given per-run noise. Returns ``(descriptors, s)``: ``(m, dim)``
    float32 rows and the arc length (m, one metre per frame on average) of every frame.
    For timings and property tests; the experiments use rendered scenarios.
    """
    if num_runs < 1 or m < 2 or dim < 1:
        raise ExperimentError(f"synthetic_runs needs num_runs >= 1, m >= 2, dim >= 1; got {num_runs}, {m}, {dim}")
    rng = np.random.default_rng(seed)
    places = int(1.6 * m) + 10
    world = np.maximum(0.3 * np.cumsum(rng.standard_normal((places, dim)), axis=0)
                       + rng.standard_normal((places, dim)), 0.0)
    descs, ss = [], []
    for r in range(num_runs):
        t = np.arange(m)
        speed = 1.0 + swing * np.sin(2 * np.pi * t / 200 + rng.uniform(0, 2 * np.pi))
        if r % 2 == 1 and stop_frames > 0:
            t0 = int(rng.integers(0, max(1, m - stop_frames)))
            speed[t0 : t0 + stop_frames] = 0.0
        s = np.clip(np.concatenate([[0.0], np.cumsum(speed[:-1])]), 0, places - 1.001)
        i0 = np.floor(s).astype(int)
        w = (s - i0)[:, None]
        d = (1 - w) * world[i0] + w * world[i0 + 1]
        descs.append((rng.uniform(0.5, 1.5) * d + np.abs(rng.standard_normal((m, dim)))).astype(np.float32))
        ss.append(s)
    return descs, ss


# --------------------------------------------------------------------------- matchers


def noisy_costs(cost: np.ndarray, sigma: float, seed: int) -> np.ndarray:
    """``cost`` plus seeded Gaussian noise of standard deviation ``sigma``, clipped at 0.

    Nodes outside a reference (cost :data:`aligner.costs.OUTSIDE_COST`) are a convention,
    not a measurement, and stay as they are.
    """
    if sigma < 0 or not math.isfinite(sigma):
        raise ExperimentError(f"noise sigma must be a finite number >= 0, got {sigma}")
    if sigma == 0:
        return cost
    rng = np.random.default_rng(seed)
    noisy = np.clip(cost + rng.normal(0.0, sigma, cost.shape), 0.0, None)
    return np.where(cost == OUTSIDE_COST, cost, noisy)


def setup_costs(setup: Setup, k_max: int) -> np.ndarray:
    """The cost volume (eq. 1) of a setup."""
    return cost_volume(setup.test_desc, list(setup.ref_descs), int(k_max))


def run_maxflow(
    setup: Setup,
    *,
    k_max: int,
    eta: float = 0.01,
    formulation: str = "paper",
    solver: str = "auto",
    noise: float = 0.0,
    noise_seed: int = 0,
    cost: np.ndarray | None = None,
    couple_references: bool = True,
) -> Alignment:
    """The max-flow aligner on a setup's descriptors (or on a given cost volume).

    ``noise > 0`` adds seeded Gaussian noise of that standard deviation to the costs
    (:func:`noisy_costs`); ``couple_references=False`` drops the edges between references.
    """
    c = setup_costs(setup, k_max) if cost is None else cost
    c = noisy_costs(c, float(noise), int(noise_seed))
    return align_costs(c, eta=eta, formulation=formulation, solver=solver, ref_lengths=setup.ref_lengths,
                       couple_references=couple_references)


def run_maxflow_independent(setup: Setup, **kwargs: Any) -> Alignment:
    """The aligner without the edges *between* references: one network per reference.

    Each reference's surface is cut on its own (occlusion edges along j only), then the
    global best match is read exactly as in the joint network (lowest local cost). The
    difference to :func:`run_maxflow` is what the inter-reference edges (i, j, k) ->
    (i+1, j, k) -- which tie the *same* shift k across references -- do. Takes
    :func:`run_maxflow`'s keyword arguments.
    """
    m = run_maxflow(setup, **kwargs, couple_references=False)
    m.method = "maxflow-independent"
    m.info["independent"] = True
    return m


def local_oracle(matches: Matches, gt: GroundTruth) -> float:
    """Share of the queries with a true match whose local match is correct in *some* reference.

    The paper's P@100R the aligner would reach if its global pick (lowest cost over
    references) always chose a right reference: the gap to the real one is the pick's loss.
    """
    ok = np.zeros(gt.num_queries, dtype=bool)
    for i in range(gt.num_references):
        ok |= gt.subset([i]).is_correct(np.zeros(gt.num_queries, dtype=np.int64), matches.local_frame[i])
    pos = gt.has_true_match()
    return float(ok[pos].mean()) if pos.any() else 0.0


#: the baselines' features (what their papers use)
BASELINE_FEATURES = {
    "seqslam": "seqslam",
    "ablem": {"extractor": "able", "conf": {"illumination_invariant": True, "alpha": 0.47}, "name": "able-ii"},
}


def run_baseline(setup: Setup, name: str, conf: Mapping[str, Any] | None = None) -> Matches:
    """A baseline (``seqslam``, ``ablem``, ``nearest``, ``random``) on a setup.

    ``nearest`` uses the setup's own descriptors; SeqSLAM and ABLE-M their papers' features
    (:data:`BASELINE_FEATURES`), computed from the same runs and cached.
    """
    from aligner.baselines import get_baseline

    conf = dict(conf or {})
    if name == "random":
        return get_baseline("random").match(setup.m, list(setup.ref_lengths), conf)
    if name == "nearest":
        return get_baseline("nearest").match(setup.test_desc, list(setup.ref_descs),
                                             {"descriptor": _array_extractor(setup.feature), **conf})
    if name not in BASELINE_FEATURES:
        raise ExperimentError(f"unknown baseline {name!r}; choose from seqslam, ablem, nearest, random")
    spec = feature_spec(conf.pop("feature", BASELINE_FEATURES[name]))
    ds = load_dataset(setup.root)
    x = run_features(ds[setup.test], spec)
    ys = [run_features(ds[r], spec) for r in setup.references]
    return get_baseline(name).match(x, ys, {"descriptor": spec["extractor"], "descriptor_conf": spec["conf"], **conf})


def _array_extractor(spec: Mapping[str, Any]) -> str:
    # nearest takes (n, D) arrays as ready descriptors; it only asks the extractor whether
    # they are binary, and a transformed feature is float whatever its extractor
    return "hog" if spec.get("transform") or not _is_binary(spec) else spec["extractor"]


def _is_binary(spec: Mapping[str, Any]) -> bool:
    from aligner.descriptors import get_extractor

    return bool(get_extractor(spec["extractor"], spec["conf"]).binary)


# --------------------------------------------------------------------------- energies


def cut_labels(source_side: np.ndarray) -> np.ndarray:
    """``(N, m)`` prefix labels of a cut: the first cut shift edge of every column.

    For a prefix cut (the exact graph; the paper graph unless it cut a column twice) this
    is the column's label; for a column cut more than once it is the lowest cut.
    """
    s = np.asarray(source_side, dtype=bool)
    return np.cumprod(s, axis=-1).sum(axis=-1) - 1


def exact_energy(cost: np.ndarray, eta: float, labels: np.ndarray) -> float:
    """The exact formulation's energy of a prefix labelling (the capacity of its cut in the exact graph)."""
    return labelling_energy(build_network(cost, eta, "exact"), labels)


# --------------------------------------------------------------------------- metrics


def paper_precision_at_full_recall(matches: Matches, gt: GroundTruth) -> float:
    """The paper's precision at 100 % recall: precision with every query accepted.

    Section V-A: ``P = TP / (TP + FP)``, ``R = TP / (TP + FN)`` with "all undetected matches
    considered FN" -- a wrongly matched query is an FP, not an FN. Accepting every query
    leaves no FN, so recall is 100 % and precision is the fraction of correct matches among
    all matched queries. (The project's :func:`aligner.metrics.precision_at_full_recall`
    follows VPR_Tutorial instead: a wrong match also costs recall, so 100 % recall needs
    every query right and P@100R is 0 after the first mistake.)
    """
    ok = accepted_mask(matches)
    if not ok.any():
        return 0.0
    correct = gt.is_correct(matches.best_ref, matches.best_frame)
    return float(correct[ok].sum() / ok.sum())


def paper_pr_curve(matches: Matches, gt: GroundTruth) -> tuple[np.ndarray, np.ndarray]:
    """The paper's PR curve: ``(precision, recall)`` at every distinct score, anchor ``(R=0, P=1)`` first.

    ``R = TP / (TP + FN)`` where FN counts the *rejected* queries that have a true match
    (section V-A), so accepting everything reaches ``R = 1`` at ``P`` = the fraction of
    correct matches (:func:`paper_precision_at_full_recall`).
    """
    ok = accepted_mask(matches)
    correct = gt.is_correct(matches.best_ref, matches.best_frame) & ok
    positive = gt.has_true_match()
    order = np.argsort(np.where(ok, matches.score, np.inf), kind="stable")
    order = order[ok[order]]
    score = matches.score[order]
    tp = np.cumsum(correct[order])
    n_acc = np.arange(1, len(order) + 1)
    acc_pos = np.cumsum(positive[order])  # accepted queries that have a true match
    last = np.flatnonzero(np.r_[score[1:] != score[:-1], True]) if len(score) else np.zeros(0, dtype=int)
    tp, n_acc, acc_pos = tp[last], n_acc[last], acc_pos[last]
    fn = positive.sum() - acc_pos
    with np.errstate(invalid="ignore", divide="ignore"):
        recall = np.where(tp + fn > 0, tp / (tp + fn), 0.0)
    return np.r_[1.0, tp / n_acc], np.r_[0.0, recall]


def paper_auc(matches: Matches, gt: GroundTruth) -> float:
    """Area under :func:`paper_pr_curve` (trapezoid rule in recall order)."""
    p, r = paper_pr_curve(matches, gt)
    order = np.argsort(r, kind="stable")
    return float(np.trapezoid(p[order], r[order]))


def scaled_thresholds(setup: Setup, paper_metres_per_frame: float = 1.0) -> tuple[float, ...]:
    """The paper's Table I thresholds (7/10/15 m at IIIT-H's ~1 m per frame) scaled to a route.

    IIIT-H at 10 fps moves ~1 m per frame; our routes are shorter and sampled more coarsely,
    so the thresholds keep their size in *frames*: ``T * (our metres per frame) / 1 m``.
    """
    f = setup.metres_per_frame / paper_metres_per_frame if math.isfinite(setup.metres_per_frame) else 1.0
    return tuple(round(t * f, 2) for t in ERROR_THRESHOLDS_M)


def evaluate(matches: Matches, gt: GroundTruth, *, error_thresholds_m: Sequence[float] = ERROR_THRESHOLDS_M) -> dict[str, Any]:
    """Every figure of one run: AUC, both P@100R, R@100P, R@1/5/10 and (metric truth) Table I errors."""
    s = summary(matches, gt)
    row: dict[str, Any] = {
        "auc": s["auc"],
        "auc_paper": paper_auc(matches, gt),
        "p100r_paper": paper_precision_at_full_recall(matches, gt),
        "p100r": s["p_at_100r"],
        "r100p": s["r_at_100p"],
        "r1": s["recall@1"],
        "r5": s["recall@5"],
    }
    if gt.num_references > 1:
        row["local_oracle"] = local_oracle(matches, gt)
    if gt.is_metric:
        e = localisation_errors(matches, gt, tuple(error_thresholds_m))
        row["mean_err_m"] = e["mean_error_m"]
        row["var_err_m2"] = e["variance_m2"]
        for k, t in enumerate(error_thresholds_m):
            row[f"pct_gt_T{k + 1}"] = e[f"pct_beyond_{t:g}m"]
    return row


# --------------------------------------------------------------------------- parallel settings

_SHARED: dict[str, Any] = {}


def _init_worker(shared: dict[str, Any]) -> None:
    _SHARED.clear()
    _SHARED.update(shared)


def shared() -> dict[str, Any]:
    """The data :func:`run_parallel` gave every worker (and the parent, when run inline)."""
    return _SHARED


def resolve_workers(workers: int | None) -> int:
    """``None`` -> all cores; otherwise a positive integer."""
    if workers is None:
        return max(1, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ExperimentError(f"workers must be a positive integer, got {workers!r}")
    return int(workers)


def run_parallel(fn: Callable[[Any], Any], tasks: Sequence[Any], *, workers: int | None = None,
                 shared_data: dict[str, Any] | None = None, desc: str = "settings", progress: bool = True) -> list[Any]:
    """``[fn(t) for t in tasks]`` over processes, in order; ``shared_data`` reaches every worker once.

    ``fn`` must be a module-level function; it reads the shared data with :func:`shared`.
    """
    from tqdm import tqdm

    n = min(resolve_workers(workers), max(1, len(tasks)))
    if n == 1:
        _init_worker(shared_data or {})
        return [fn(t) for t in tqdm(tasks, desc=desc, unit="setting", disable=not progress, leave=False)]
    with ProcessPoolExecutor(max_workers=n, initializer=_init_worker, initargs=(shared_data or {},)) as pool:
        return list(tqdm(pool.map(fn, tasks), total=len(tasks), desc=desc, unit="setting",
                         disable=not progress, leave=False))


# --------------------------------------------------------------------------- outputs


def _cell(v: Any, digits: int = 3) -> str:
    if v is None:
        return "-"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return f"{v:.{digits}f}"
    return str(v)


def rows_to_csv(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None) -> str:
    """Rows as CSV text (floats with 6 decimals, so the bytes are stable)."""
    columns = list(columns or _columns(rows))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([_cell(r.get(c, ""), 6) for c in columns])
    return buf.getvalue()


def _columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    cols: list[str] = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    return cols


def markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str] | None = None,
                   headers: Mapping[str, str] | None = None, digits: int = 3) -> str:
    """Rows as a Markdown table (numbers right-aligned)."""
    columns = list(columns or _columns(rows))
    headers = dict(headers or {})
    def is_num(v: Any) -> bool:
        return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))

    # a column is numeric when every value it has is a number (missing cells do not count)
    numeric = {c: any(is_num(r.get(c)) for r in rows) and all(is_num(r.get(c)) or r.get(c) is None for r in rows)
               for c in columns}
    lines = ["| " + " | ".join(headers.get(c, c) for c in columns) + " |",
             "|" + "|".join("---:" if numeric[c] else "---" for c in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(c, ""), digits) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def write_json_atomic(path: Path, data: Any) -> Path:
    """JSON (sorted keys, 2-space indent; NaN/inf as null) written atomically."""
    return atomic.write_json_atomic(path, atomic.jsonable(data))


def save_figure(fig: Any, path: Path, dpi: int = 80) -> Path:
    """Save a matplotlib figure as PNG atomically and close it."""
    # no timestamp in the PNG, so the same numbers give the same bytes
    return atomic.save_figure(fig, path, dpi, metadata={"Software": None}, bbox_inches="tight")


def versions() -> dict[str, str]:
    """Versions of what produced a result (recorded with it)."""
    import platform

    import cv2
    import networkx
    import scipy

    try:
        import maxflow

        mf = getattr(maxflow, "__version__", "?")
    except ImportError:  # pragma: no cover - a dependency
        mf = "missing"
    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "opencv": cv2.__version__, "networkx": networkx.__version__, "pymaxflow": mf}


def write_results(out_dir: Path, stem: str, rows: Sequence[Mapping[str, Any]], conf: Mapping[str, Any],
                  extra: Mapping[str, Any] | None = None) -> dict[str, Path]:
    """``<stem>.csv`` (the rows) and ``<stem>.json`` (rows + configuration + seed + versions), atomically."""
    out_dir = Path(out_dir)
    paths = {"csv": write_text_atomic(out_dir / f"{stem}.csv", rows_to_csv(rows))}
    paths["json"] = write_json_atomic(out_dir / f"{stem}.json", {
        "experiment": stem, "conf": conf, "rows": list(rows), "versions": versions(), **(extra or {})})
    return paths


# --------------------------------------------------------------------------- command line


def experiment_cli(
    confs: Mapping[str, Mapping[str, Any]],
    main: Callable[..., list[dict[str, Any]]],
    *,
    description: str,
    default_conf: str,
    default_out: Path,
    default_workers: int | None = None,
    argv: Sequence[str] | None = None,
) -> int:
    """The ``--conf NAME --out DIR --workers N`` front end every experiment script shares.

    Bad arguments exit 2 with a message naming them, before any work.
    """
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--conf", default=default_conf, help=f"named configuration: {', '.join(confs)} (default {default_conf})")
    p.add_argument("--out", type=Path, default=default_out, help=f"output folder (default {default_out})")
    p.add_argument("--workers", type=int, default=default_workers,
                   help="processes for independent settings (default: all cores)" if default_workers is None
                   else f"processes (default {default_workers})")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    if args.conf not in confs:
        p.error(f"--conf {args.conf!r}: unknown configuration; choose from {', '.join(confs)}")
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers {args.workers}: must be >= 1")
    t0 = time.perf_counter()
    try:
        main(copy.deepcopy(dict(confs[args.conf])), args.out, workers=args.workers, progress=not args.quiet)
    except (ExperimentError, OSError, ValueError) as e:
        print(f"{Path(sys.argv[0]).name}: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


__all__ = [
    "SCENARIOS", "scenarios", "ExperimentError", "Setup", "check_scenario", "scenario_generator_config", "scenario_path",
    "is_rendered", "scenario_dataset",
    "feature_spec", "is_float_feature", "run_features", "condition_name", "make_setup", "SETUP_KEYS", "split_entry",
    "check_entries", "prepare_setups", "describe_setup", "required_shift", "true_drift",
    "covering_k_max", "window_coverage", "noisy_costs", "setup_costs", "run_maxflow", "run_maxflow_independent",
    "local_oracle", "run_baseline",
    "BASELINE_FEATURES", "cut_labels", "exact_energy", "paper_precision_at_full_recall", "paper_pr_curve",
    "paper_auc", "scaled_thresholds", "synthetic_runs",
    "evaluate", "run_parallel", "shared", "resolve_workers", "rows_to_csv", "markdown_table",
    "write_text_atomic", "write_json_atomic", "save_figure", "versions", "write_results", "experiment_cli",
]
