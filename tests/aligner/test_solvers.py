"""Solvers agree with the networkx reference; for N = 1 the DP oracles agree with max flow."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from aligner.align import align_costs
from aligner.dp import chain_dp, chain_energy, chain_min_cut_value, chain_terms
from aligner.network import build_network, prefix_source_side
from aligner.solvers import SolverError, resolve_solver, solve

ETAS = st.one_of(st.sampled_from([0.0, 0.01, 1.0, np.inf]), st.floats(0.0, 5.0))


@st.composite
def volumes(draw, max_n: int = 3, max_m: int = 6, max_k: int = 3):
    N = draw(st.integers(1, max_n))
    m = draw(st.integers(1, max_m))
    k = draw(st.integers(1, max_k))
    costs = st.floats(0.0, 2.0, allow_nan=False, allow_infinity=False)
    return draw(arrays(np.float64, (N, m, 2 * k + 1), elements=costs))


def dp_oracle(cost2d: np.ndarray, eta: float, formulation: str) -> float:
    """The issue's DP, written out plainly: O(m K^2), pairwise cost = the occlusion
    capacities between the two levels (exact) or only those of a drop (paper)."""
    shift, occ = chain_terms(cost2d, eta)
    m, n = shift.shape
    best = shift[0].copy()
    for j in range(1, m):
        new = np.empty(n)
        for b in range(n):
            options = []
            for a in range(n):
                lo, hi = min(a, b), max(a, b)
                between = occ[j - 1, lo + 1 : hi + 1]
                pay = between.sum() if (formulation == "exact" or b < a) and hi > lo else 0.0
                options.append(best[a] + pay)
            new[b] = shift[j, b] + min(options)
        best = new
    return float(best.min())


@settings(max_examples=250, deadline=None)
@given(cost=volumes(), eta=ETAS, formulation=st.sampled_from(["paper", "exact"]))
def test_every_solver_matches_networkx(cost, eta, formulation):
    net = build_network(cost, eta, formulation)
    ref = solve(net, "networkx")
    assert net.cut_capacity(ref.source_side) == pytest.approx(ref.flow_value, rel=1e-9, abs=1e-12)
    solvers = ["maxflow", "scipy"] + (["dp"] if cost.shape[0] == 1 else [])
    for name in solvers:
        cut = solve(net, name)
        assert cut.source_side.shape == cost.shape and cut.source_side.dtype == bool
        tol = 1e-6 * ref.flow_value
        if name == "scipy":  # integer capacities: its documented rounding bound
            edges = net.cut_edges(cut.source_side).sum() + net.cut_edges(ref.source_side).sum()
            tol = max(tol, edges * cut.info["edge_rounding"])
        assert abs(cut.flow_value - ref.flow_value) <= tol + 1e-15, name
        # the returned side is a cut of that capacity in the real (unrounded) graph
        assert abs(net.cut_capacity(cut.source_side) - ref.flow_value) <= tol + 1e-15, name


@settings(max_examples=250, deadline=None)
@given(cost=volumes(max_n=1, max_m=8, max_k=4), eta=ETAS)
def test_chain_dp_oracles(cost, eta):
    """N = 1: exact graph — the DP optimum is the max flow. Paper graph — the one-sided DP
    is an upper bound (it only sees prefix cuts), exact whenever its certificate holds,
    and the dual shortest path (non-prefix cuts too) is the max flow."""
    for formulation in ["paper", "exact"]:
        net = build_network(cost, eta, formulation)
        flow = solve(net, "networkx").flow_value
        sol = chain_dp(net.shift[0], net.occ_j[0], formulation)
        if np.isfinite(eta):
            assert sol.value == pytest.approx(dp_oracle(cost[0], eta, formulation), rel=1e-9, abs=1e-12)
        assert chain_energy(sol.labels, net.shift[0], net.occ_j[0], formulation) == pytest.approx(sol.value, rel=1e-9, abs=1e-12)
        assert net.cut_capacity(prefix_source_side(sol.labels, cost.shape[2])[None]) == pytest.approx(sol.value, rel=1e-9, abs=1e-12)
        assert sol.value >= flow - 1e-9 * max(1.0, flow)
        if formulation == "exact":
            assert sol.certified and sol.value == pytest.approx(flow, rel=1e-9, abs=1e-12)
        elif sol.certified:
            assert sol.value == pytest.approx(flow, rel=1e-9, abs=1e-12)
        assert chain_min_cut_value(net.shift[0], net.occ_j[0], formulation) == pytest.approx(flow, rel=1e-9, abs=1e-12)


def random_walk_chain(m: int, k_max: int, seed: int, n_refs: int = 1) -> np.ndarray:
    """Costs like real ones: low along a wandering true shift, noisy elsewhere, 2.0 outside."""
    rng = np.random.default_rng(seed)
    K = 2 * k_max + 1
    out = np.empty((n_refs, m, K))
    for i in range(n_refs):
        true = np.clip(np.cumsum(rng.choice([-1, 0, 0, 0, 1], m)), -k_max, k_max)
        level = np.arange(K)[None, :] - k_max
        cost = 0.55 + 0.15 * rng.standard_normal((m, K)) + 0.04 * np.abs(level - true[:, None])
        cost[np.arange(m), true + k_max] -= 0.3
        frame = np.arange(m)[:, None] + level
        out[i] = np.where((frame < 0) | (frame >= m), 2.0, np.clip(cost, 0.0, 2.0))
    return out


@pytest.mark.parametrize("formulation", ["paper", "exact"])
def test_dp_equals_maxflow_on_a_1200_frame_chain(formulation):
    cost = random_walk_chain(1200, 10, seed=7)
    net = build_network(cost, 0.01, formulation)
    sol = chain_dp(net.shift[0], net.occ_j[0], formulation)
    assert sol.certified
    fast = solve(net, "maxflow")
    assert sol.value == pytest.approx(fast.flow_value, rel=1e-9)
    assert solve(net, "scipy").flow_value == pytest.approx(fast.flow_value, rel=1e-6)
    dp = solve(net, "dp")
    assert dp.solver == "dp" and net.cut_capacity(dp.source_side) == pytest.approx(fast.flow_value, rel=1e-9)
    # At eta = 0.01 the paper graph never needed a second cut here either.
    assert (net.cuts_per_column(fast.source_side) == 1).all()


def test_dp_equals_maxflow_with_strong_smoothing():
    """At eta = 1 the smoothing term matters (the labelling is far from per-column), and the
    exact graph's DP still equals max flow."""
    cost = random_walk_chain(1200, 5, seed=8)
    net = build_network(cost, 1.0, "exact")
    sol = chain_dp(net.shift[0], net.occ_j[0], "exact")
    cut = solve(net, "maxflow")
    assert sol.value == pytest.approx(cut.flow_value, rel=1e-9)
    independent = (net.shift[0].argmin(axis=1) != sol.labels).mean()
    assert independent > 0.05  # smoothing changed a good share of the labels


@settings(max_examples=100, deadline=None)
@given(cost=volumes(max_m=5), formulation=st.sampled_from(["paper", "exact"]))
def test_eta_zero_is_a_per_column_choice(cost, formulation):
    """eta = 0: occlusion edges have capacity 0, the columns decouple and each one is cut at
    its cheapest shift edge, the pair of adjacent levels with the lowest mean cost. The
    flow is the sum of those minima, in both formulations."""
    shift = (cost[..., :-1] + cost[..., 1:]) / 2
    cut = solve(build_network(cost, 0.0, formulation), "networkx")
    assert cut.flow_value == pytest.approx(shift.min(axis=-1).sum(), rel=1e-9, abs=1e-12)
    a = align_costs(cost, eta=0.0, formulation=formulation, solver="maxflow")
    chosen = a.shift + (cost.shape[2] - 1) // 2
    chosen_cost = np.take_along_axis(cost, chosen[..., None], -1)[..., 0]
    # each chosen level is an endpoint of a cheapest shift edge of its column...
    pair_min = shift.min(axis=-1)
    lo_ok = np.take_along_axis(np.pad(shift, ((0, 0), (0, 0), (0, 1)), constant_values=np.inf), chosen[..., None], -1)[..., 0]
    hi_ok = np.take_along_axis(np.pad(shift, ((0, 0), (0, 0), (1, 0)), constant_values=np.inf), chosen[..., None], -1)[..., 0]
    assert np.all(np.isclose(lo_ok, pair_min) | np.isclose(hi_ok, pair_min))
    # ...and never costs more than the column's cheapest pair mean (it is the pair's min)
    assert np.all(chosen_cost <= pair_min + 1e-12)


def test_eta_zero_is_not_the_per_column_argmin():
    """An isolated cheap node next to expensive ones loses to a cheap pair."""
    cost = np.array([[[0.0, 1.0, 1.0, 0.1, 0.1]]])
    a = align_costs(cost, eta=0.0, ref_lengths=[10])
    assert a.shift[0, 0] in (1, 2)  # levels 3 or 4, not level 0 (the argmin)


@pytest.mark.parametrize("formulation", ["paper", "exact"])
def test_eta_infinite_never_cuts_an_occlusion_edge(formulation):
    cost = random_walk_chain(40, 4, seed=3, n_refs=3)
    for solver in ["networkx", "maxflow", "scipy"]:
        net = build_network(cost, np.inf, formulation)
        cut = solve(net, solver)
        assert np.isfinite(cut.flow_value) and net.cut_capacity(cut.source_side) == pytest.approx(cut.flow_value, rel=1e-6)
        S = cut.source_side
        if formulation == "exact":  # no occlusion edge cut either way: one flat surface
            assert (S == S[0, 0]).all()
        else:  # an S->T occlusion edge is never cut: source sets only grow along +j and +i
            assert (S[:, :-1] <= S[:, 1:]).all() and (S[:-1] <= S[1:]).all()
    one = build_network(cost[:1], np.inf, formulation)
    assert solve(one, "dp").flow_value == pytest.approx(solve(one, "maxflow").flow_value, rel=1e-9)


def test_solver_names():
    assert resolve_solver("auto", 1) == "dp" and resolve_solver("auto", 3) == "maxflow"
    with pytest.raises(SolverError, match="unknown solver 'gurobi'"):
        resolve_solver("gurobi", 1)
    with pytest.raises(SolverError, match="one reference only"):
        solve(build_network(np.ones((2, 3, 3)), 0.01, "paper"), "dp")


def test_same_input_same_output():
    cost = random_walk_chain(300, 6, seed=11, n_refs=2)
    a = align_costs(cost, formulation="exact")
    b = align_costs(cost.copy(), formulation="exact")
    np.testing.assert_array_equal(a.source_side, b.source_side)
    np.testing.assert_array_equal(a.best_frame, b.best_frame)
    assert a.flow_value == b.flow_value


def test_networkx_reference_side_is_a_min_cut_where_bks_trees_are_not():
    """A volume (found by the property test above) where nx.minimum_cut's partition from
    boykov_kolmogorov's trees is the source alone, across infinite arcs: the reference's
    source side is taken from the residual network, so its cut is the flow."""
    cost = np.array([[[2.0, 0.0, 1.492958831657383], [0.0, 1.0, 0.5], [0.0, 0.0, 0.0]],
                     [[0.17109121048744494, 0.3458093790647752, 1.2708473330213732], [1.0, 1.0, 0.0], [1.0, 0.0, 0.0]]])
    net = build_network(cost, 1.0, "exact")
    ref = solve(net, "networkx")
    assert net.cut_capacity(ref.source_side) == pytest.approx(ref.flow_value, rel=1e-12)
    assert ref.flow_value == pytest.approx(solve(net, "maxflow").flow_value, rel=1e-9)
