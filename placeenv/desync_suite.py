"""The desynchronised suite: does the default find the right alignment whatever the speeds?

Synchronised data proves nothing about matching (the flat surface ``k = 0`` is its
answer), so the suite is built from runs that move at other speeds than their
references, with exact truth:

- **Gardens Point, re-timed** (:mod:`aligner.retime`): the real day_left / day_right /
  night_right walks, the test run subsampled to double speed, half speed, stop-and-go
  with repeated and skipped stretches, variable speed, and a constant offset; the truth
  of test frame ``j`` is source frame ``index[j]`` in every reference (+-2 frames);
- **generated, desynchronised presets** (``iiith-like`` stop-and-go traffic and
  ``stlucia-like`` varying speeds, shrunk to test size), truth in metres from arc length.

Every case is scored (share of test frames whose global best match is correct) for the
default (:func:`aligner.align.align` with no tuning argument), for a grid of
:data:`GRID` hand-set (formulation, eta, k_max) settings, for single-frame nearest
neighbour in the default's own band, and for the DAG shortest path baseline.
``scripts/desync_suite.py`` prints and writes the table; ``tests/aligner/test_desync_suite.py``
asserts the claims on it.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from aligner.align import align
from aligner.baselines import dag
from aligner.descriptors import get_extractor
from aligner.matches import Matches
from aligner.metrics import GroundTruth
from aligner.retime import VARIANTS, retime
from aligner.velocity import normalise
from aligner.sequences import load_sequence
from placeenv.experiments.scenarios import scenarios

#: the hand-set grid: 8 velocity, 8 paper, 8 exact settings (formulation, eta, k_max)
GRID: tuple[tuple[str, float, Any], ...] = tuple(
    [("velocity", e, k) for e in (0.2, 0.5, 1.0, 2.0) for k in ("auto", 10)]
    + [(f, e, k) for f in ("paper", "exact") for e in (0.01, 0.1, 0.3, 1.0) for k in (5, 20)]
)
#: Gardens Point pairs (test, references): each test against the other two walks
GARDENS_POINT_PAIRS = (
    ("day_left", ("day_right", "night_right")),
    ("night_right", ("day_left", "day_right")),
)
#: Gardens Point tolerance in frames (VPR-Bench's +-2)
GP_TOLERANCE = 2
#: frame size the Gardens Point walks are described at
GP_SIZE = (320, 180)

#: generated desynchronised scenarios at test size (see :mod:`placeenv.experiments`)
GENERATED: dict[str, dict[str, Any]] = {
    # the experiments' quick IIIT-H-like scenario: stop-and-go, 200 m, references noon and winter
    **scenarios("quick", "iiith-like"),
    "stlucia-like": {
        "preset": "stlucia-like", "seed": 0, "size": [96, 72], "tolerance_m": 6.0,
        "overrides": {"route": {"length": 300.0}},
    },
}


@dataclass
class Case:
    """One suite case: descriptors, truth, and how it was made."""

    name: str
    test_desc: np.ndarray
    ref_descs: tuple[np.ndarray, ...]
    gt: GroundTruth


def gardens_point_descriptors(root: Path, descriptor: str = "hog") -> dict[str, np.ndarray]:
    """HOG of every frame of the three walks at :data:`GP_SIZE`."""
    ex = get_extractor(descriptor)
    return {run: ex(load_sequence(Path(root) / run, size=GP_SIZE).images)
            for run in ("day_left", "day_right", "night_right")}


def gardens_point_cases(descs: dict[str, np.ndarray], variants: Sequence[str] = tuple(VARIANTS)) -> list[Case]:
    """Every re-timing of every test walk of :data:`GARDENS_POINT_PAIRS`."""
    cases = []
    for test, refs in GARDENS_POINT_PAIRS:
        for v in variants:
            idx = retime(len(descs[test]), v)
            truth = np.tile(idx, (len(refs), 1))
            cases.append(Case(f"gp:{test}:{v}", descs[test][idx], tuple(descs[r] for r in refs),
                              GroundTruth.from_frames(truth, GP_TOLERANCE)))
    return cases


def generated_cases(names: Sequence[str] = tuple(GENERATED), progress: bool = False) -> list[Case]:
    """The generated scenarios, rendered into the cache on first use (HOG, metric truth)."""
    from placeenv.experiments import make_setup, scenario_dataset

    cases = []
    for name in names:
        entry = dict(GENERATED[name])
        tol = entry.pop("tolerance_m")
        setup = make_setup(scenario_dataset(entry, workers=1, progress=progress), tolerance_m=tol, progress=progress)
        cases.append(Case(f"gen:{name}", setup.test_desc, tuple(setup.ref_descs), setup.gt))
    return cases


def accuracy(m: Matches, gt: GroundTruth) -> float:
    """Share of test frames whose global best match is correct (R@1 over all queries)."""
    ok = gt.is_correct(m.best_ref, m.best_frame) & (m.best_frame >= 0)
    return float(np.mean(ok))


def nearest_whole(case: Case) -> Matches:
    """Single-frame nearest neighbour over every whole reference on the default's own node
    costs (before the sequence lines and the search): exactly what those two add."""
    from aligner.sequence_costs import centred_unit, node_costs

    t = centred_unit(case.test_desc, "test")
    z = [node_costs(t, centred_unit(r, "reference")) for r in case.ref_descs]
    fr = np.stack([np.argmin(c, axis=1) for c in z])
    cost = np.stack([c[np.arange(len(t)), f] for c, f in zip(z, fr)]).astype(np.float64)
    best = np.argmin(cost, axis=0)
    cols = np.arange(len(t))
    return Matches("nearest", best, fr[best, cols], cost[best, cols], fr, cost)


def nearest_in_band(result: Any) -> Matches:
    """Single-frame nearest neighbour restricted to the default's band, picked on the
    same normalised costs: exactly what the sequence prior adds."""
    N, m, K = result.cost.shape
    frames = result.band_centre[..., None] + (np.arange(K) - result.k_max)[None, None, :]
    inside = (frames >= 0) & (frames < np.asarray(result.ref_lengths)[:, None, None])
    c = np.where(inside, result.cost, np.inf)
    a = np.argmin(c, axis=2)
    fr = np.take_along_axis(frames, a[..., None], axis=2)[..., 0]
    # the same scale as the default's pick: each reference's band costs as robust z-scores
    z = np.stack([normalise(c[i], inside[i])[np.arange(m), a[i]] for i in range(N)])
    best = np.argmin(z, axis=0)
    cols = np.arange(m)
    return Matches("nearest-band", best, fr[best, cols], z[best, cols], fr, z)


def run_case(case: Case, grid: Sequence[tuple[str, float, Any]] = GRID) -> dict[str, float]:
    """Accuracy of the default, the grid, nearest-in-band and DAG on one case."""
    row: dict[str, float] = {}
    default = align(case.test_desc, list(case.ref_descs))
    row["default"] = accuracy(default, case.gt)
    row["nearest"] = accuracy(nearest_whole(case), case.gt)
    # the previous round's default, the velocity chain, and nearest neighbour in its band:
    # the claims this suite was built for
    velocity = align(case.test_desc, list(case.ref_descs), formulation="velocity")
    row["velocity_default"] = accuracy(velocity, case.gt)
    row["nearest_band"] = accuracy(nearest_in_band(velocity), case.gt)
    row["dag"] = accuracy(dag.match(case.test_desc, list(case.ref_descs)), case.gt)
    for form, eta, k in grid:
        res = align(case.test_desc, list(case.ref_descs), formulation=form, eta=eta, k_max=k)
        row[f"{form} eta={eta} k={k}"] = accuracy(res, case.gt)
    return row


def summarise(rows: dict[str, dict[str, float]]) -> dict[str, Any]:
    """Per case: best of grid and the default's gap to it; over all: the means."""
    out = {}
    for name, r in rows.items():
        grid = {k: v for k, v in r.items() if k not in ("default", "nearest", "velocity_default", "nearest_band", "dag")}
        best_k = max(grid, key=grid.get)
        out[name] = {"default": r["default"], "best_grid": grid[best_k], "best_setting": best_k,
                     "gap": r["default"] - grid[best_k], "velocity_default": r["velocity_default"],
                     "velocity_gap": r["velocity_default"] - grid[best_k], "nearest": r["nearest"],
                     "nearest_band": r["nearest_band"], "dag": r["dag"]}
    return out
