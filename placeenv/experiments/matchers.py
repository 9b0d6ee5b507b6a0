"""Matchers on a setup: the max-flow aligner (with seeded cost noise), the baselines, energies.

:func:`run_maxflow` (cost volume -> :func:`aligner.align.align_costs`) and
:func:`run_baseline` (SeqSLAM, ABLE-M, nearest, random on cached features), plus the
synthetic descriptor runs the speed experiment and property tests use.
"""
from __future__ import annotations

import math
from typing import Any, Mapping

import numpy as np

from aligner.align import Alignment, align_costs
from aligner.costs import OUTSIDE_COST, cost_volume
from aligner.matches import Matches
from aligner.metrics import GroundTruth
from aligner.network import build_network, labelling_energy
from scenes.dataset import load_dataset

from .errors import ExperimentError
from .features import feature_spec, run_features
from .setups import Setup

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
