"""Controlled ablations: the trends the paper claims, asserted on small generated scenarios.

Every test asserts a trend, not a number. "At least as good" is asserted as ``>=``; a
"beats" has a strict margin, justified where it is used. P@100R here is the paper's
(section V-A: precision with every query accepted, see
:func:`placeenv.experiments.paper_precision_at_full_recall`).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aligner.align import align_costs
from aligner.costs import OUTSIDE_COST
from placeenv.experiments import (
    Setup,
    covering_k_max,
    cut_labels,
    evaluate,
    exact_energy,
    paper_precision_at_full_recall,
    run_maxflow,
    setup_costs,
    true_drift,
    window_coverage,
)


def p100r(setup: Setup, **kw) -> float:
    return paper_precision_at_full_recall(run_maxflow(setup, **kw), setup.gt)


def ref(setup: Setup, name: str) -> int:
    return setup.references.index(name)


# --------------------------------------------------------------------------- k_max


def test_desync_scenario_is_desynchronised(setups):
    # the premise of the k_max tests: frame j is far from place j in every reference
    s = setups["desync"]
    assert true_drift(s.gt) >= 20
    for i in range(s.num_references):
        assert true_drift(s.gt.subset([i])) >= 20, s.references[i]


def test_desync_kmax_covering_the_drift_beats_one_that_does_not(setups):
    # One reference in nearly the test's condition, so the descriptor is not the bottleneck.
    s = setups["desync"].subset([ref(setups["desync"], "noon")])
    drift = true_drift(s.gt)
    covering, short = drift + 2, drift // 2
    ceiling = window_coverage(s.gt, short)
    assert ceiling < 1.0, "the short window must not cover the drift"
    p_short, p_cover = p100r(s, k_max=short), p100r(s, k_max=covering)
    # No matcher restricted to +-short can be right where no correct frame lies within it,
    # so the short window's precision is bounded by its coverage...
    assert p_short <= ceiling + 1e-12
    # ...and "beats" means beating that bound: better than the short window could ever be.
    assert p_cover > ceiling


def test_desync_kmax_all_references(setups):
    s = setups["desync"]
    drift = true_drift(s.gt)
    p_cover, p_short = p100r(s, k_max=drift + 2), p100r(s, k_max=drift // 2)
    # With several references the short window's bound is weaker (any reference may hold a
    # correct frame), so only strictly better is asserted here.
    assert p_cover > p_short


@pytest.mark.parametrize("metric", ["p100r_paper", "auc"])
def test_sync_small_kmax_at_least_as_good_as_large(setups, metric):
    s = setups["sync"]
    assert true_drift(s.gt) <= 1, "the premise: synchronised runs"
    values = {k: evaluate(run_maxflow(s, k_max=k), s.gt)[metric] for k in (1, 5, 20, 60)}
    # a larger window only adds distractors when the true match is at k = 0
    assert values[1] >= values[5] >= values[60]
    assert values[1] >= values[20] >= values[60]


def test_sync_small_kmax_per_reference(setups):
    s = setups["sync"]
    for i, name in enumerate(s.references):
        sub = s.subset([i])
        assert p100r(sub, k_max=1) >= p100r(sub, k_max=40), name


# --------------------------------------------------------------------------- references


def test_closer_second_reference_raises_precision(setups):
    s = setups["desync"]
    far, close = ref(s, "winter"), ref(s, "noon")
    k = covering_k_max(s.gt) + 2
    p_far = p100r(s.subset([far]), k_max=k)
    p_close = p100r(s.subset([close]), k_max=k)
    p_both = p100r(s.subset([far, close]), k_max=k)
    # "closer" checked by measurement, not only by the conditions' names
    assert p_close > p_far
    # "raises": the pair recovers at least half of what the closer reference offers over the
    # far one (a strict margin well above one query's 1/m); adding it is not a tie-break.
    assert p_both - p_far >= 0.5 * (p_close - p_far)


# --------------------------------------------------------------------------- eta

NOISE_SEEDS = (0, 1, 2)


@pytest.mark.parametrize("formulation", ["paper", "exact"])
@pytest.mark.parametrize("refs", [("noon",), ("noon", "winter")], ids=["N=1", "N=2"])
def test_eta_with_noisy_costs_at_least_as_good_as_eta_zero(setups, formulation, refs):
    s = setups["desync"].subset([ref(setups["desync"], r) for r in refs])
    k = covering_k_max(s.gt) + 2
    cost = setup_costs(s, k)
    sigma = float(cost[cost != OUTSIDE_COST].std())  # noise as large as the costs' own spread

    def mean_p(eta: float) -> float:
        # the expectation over noise draws, estimated on a few seeded draws
        return float(np.mean([p100r(s, k_max=k, eta=eta, formulation=formulation, cost=cost, noise=sigma,
                                    noise_seed=seed) for seed in NOISE_SEEDS]))

    p0 = mean_p(0.0)
    for eta in (0.001, 0.01, 0.1):
        assert mean_p(eta) >= p0, f"eta={eta}"


# --------------------------------------------------------------------------- formulations


def _energies(cost: np.ndarray, eta: float) -> tuple[float, float, float]:
    exact = align_costs(cost, eta=eta, formulation="exact", solver="maxflow")
    paper = align_costs(cost, eta=eta, formulation="paper", solver="maxflow")
    return (exact_energy(cost, eta, cut_labels(exact.source_side)),
            exact_energy(cost, eta, cut_labels(paper.source_side)), exact.flow_value)


@settings(max_examples=60, deadline=None)
@given(
    N=st.integers(1, 3), m=st.integers(1, 8), k_max=st.integers(1, 3),
    eta=st.sampled_from([0.0, 0.01, 0.1, 1.0, 10.0]), seed=st.integers(0, 2**31 - 1),
)
def test_exact_labelling_never_worse_in_exact_energy_random(N, m, k_max, eta, seed):
    cost = np.random.default_rng(seed).uniform(0.0, 2.0, (N, m, 2 * k_max + 1))
    e_exact, e_paper, flow = _energies(cost, eta)
    tol = 1e-9 * (1.0 + abs(e_exact))
    assert e_exact <= e_paper + tol
    # and the exact labelling's energy is its graph's min cut: the global optimum
    assert e_exact == pytest.approx(flow, rel=1e-9, abs=1e-9)


@pytest.mark.parametrize("eta", [0.01, 1.0])
def test_exact_labelling_never_worse_in_exact_energy_generated(setups, eta):
    s = setups["desync"]
    cost = setup_costs(s, 20)
    e_exact, e_paper, flow = _energies(cost, eta)
    assert e_exact <= e_paper + 1e-9 * (1.0 + e_exact)
    assert e_exact == pytest.approx(flow, rel=1e-9)
