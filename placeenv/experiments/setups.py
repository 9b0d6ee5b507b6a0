"""Setups: one test run against chosen references, described, with metric ground truth.

Ground truth comes from arc length (:meth:`aligner.metrics.GroundTruth.from_arclength`,
tolerance in metres); the ground-truth facts every experiment reports (true drift,
covering k_max, window coverage) are computed here from it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from aligner.metrics import GroundTruth
from scenes.dataset import Dataset, Run

from .errors import ExperimentError
from .features import feature_spec, run_features
from .scenarios import check_scenario, scenario_dataset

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
