"""The flow network of eqs. (2)-(5): edges against a plain-loop transcription of the
paper, and tiny cost volumes whose min cut is worked out by hand."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from aligner.align import align_costs
from aligner.dp import chain_dp, chain_min_cut_value
from aligner.network import NetworkError, build_network, labelling_energy, prefix_source_side
from aligner.solvers import solve


def paper_edges(C: np.ndarray, eta: float, formulation: str) -> dict[tuple, float]:
    """Eqs. (2)-(5) transcribed node by node: {(u, v): capacity}, u, v = (i, j, a) or 's'/'t'."""
    N, m, K = C.shape
    E: dict[tuple, float] = {}
    for i, j, a in itertools.product(range(N), range(m), range(K)):
        u = (i, j, a)
        if a + 1 < K:
            E[(u, (i, j, a + 1))] = (C[u] + C[i, j, a + 1]) / 2
            if formulation == "exact":
                E[((i, j, a + 1), u)] = np.inf
        for v in [(i, j + 1, a), (i + 1, j, a)]:
            if v[0] < N and v[1] < m:
                c = eta * (C[u] + C[v]) / 2
                E[(u, v)] = c
                if formulation == "exact":
                    E[(v, u)] = c
        if a == 0:
            E[("s", u)] = np.inf
        if a == K - 1:
            E[(u, "t")] = np.inf
    return E


def brute_force_min_cut(C: np.ndarray, eta: float, formulation: str) -> float:
    """Min over every source set (levels 0 and K-1 pinned by the infinite terminal edges)."""
    N, m, K = C.shape
    E = paper_edges(C, eta, formulation)
    free = [(i, j, a) for i, j, a in itertools.product(range(N), range(m), range(1, K - 1))]
    best = np.inf
    for bits in itertools.product([False, True], repeat=len(free)):
        S = {n for n, b in zip(free, bits) if b} | {(i, j, 0) for i in range(N) for j in range(m)} | {"s"}
        cap = sum(c for (u, v), c in E.items() if u in S and v not in S)
        best = min(best, cap)
    return best


def network_as_dict(net) -> dict[tuple, float]:
    N, m, K = net.shape
    unravel = lambda n: tuple(int(x) for x in np.unravel_index(n, net.shape))
    e = net.edges
    out = {(unravel(u), unravel(v)): float(c) for u, v, c in zip(e.tails, e.heads, e.capacity)}
    out.update({("s", unravel(v)): np.inf for v in net.source_nodes})
    out.update({(unravel(u), "t"): np.inf for u in net.sink_nodes})
    return out


@pytest.mark.parametrize("formulation", ["paper", "exact"])
@pytest.mark.parametrize("shape", [(1, 4, 5), (3, 2, 3), (2, 3, 7)])
def test_edges_are_the_papers_graph(formulation, shape):
    C = np.random.default_rng(sum(shape)).random(shape) * 2
    net = build_network(C, 0.37, formulation)
    got, want = network_as_dict(net), paper_edges(C, 0.37, formulation)
    assert got.keys() == want.keys()
    for key, cap in want.items():
        assert got[key] == pytest.approx(cap, rel=1e-15), key
    assert len(net.edges.tails) == len(want) - 2 * shape[0] * shape[1]


# C[j, a] for the hand case below (N = 1, m = 2, K = 3, i.e. k_max = 1).
HAND = np.array([[[0.3, 0.1, 1.0], [1.0, 0.5, 0.4]]])


def test_hand_built_two_columns():
    """Worked out by hand (eta = 2, N = 1, m = 2, K = 3).

    Shift capacities (C[a] + C[a+1]) / 2: column 0: [0.2, 0.55]; column 1: [0.75, 0.45].
    Only the level-1 occlusion edge between the columns can be cut (levels 0 and 2 are
    pinned to s and t): w = eta (0.1 + 0.5) / 2 = 0.6. K = 3 leaves one free node per
    column, so every cut is a prefix cut with labels (L0, L1) in {0, 1}^2:

        (L0, L1)   paper                 exact
        (0, 0)     0.2 + 0.75   = 0.95   0.95
        (0, 1)     0.2 + 0.45   = 0.65   0.65 + 0.6 (a rise is paid too) = 1.25
        (1, 0)     0.55 + 0.75 + 0.6 (drop) = 1.9   1.9
        (1, 1)     0.55 + 0.45  = 1.0    1.0

    paper: min 0.65 at (0, 1): the surface rises from j=0 to j=1 for free;
    exact: min 0.95 at (0, 0): flat. Matches (lowest-cost endpoint of the cut edge):
    paper: col 0 edge 0->1 -> level 1 (0.1 < 0.3), k=0, frame 0; col 1 edge 1->2 ->
    level 2 (0.4 < 0.5), k=+1, frame 2 — outside a 2-frame reference (no match) but
    inside a 3-frame one. exact: col 0 -> level 1, frame 0; col 1 edge 0->1 -> level 1
    (0.5 < 1.0), k=0, frame 1.
    """
    expect = {
        "paper": (0.65, [[1, 0, 0], [1, 1, 0]], [0, 1]),
        "exact": (0.95, [[1, 0, 0], [1, 0, 0]], [0, 0]),
    }
    for formulation, (flow, side, shift) in expect.items():
        net = build_network(HAND, 2.0, formulation)
        assert brute_force_min_cut(HAND, 2.0, formulation) == pytest.approx(flow)
        for solver in ["networkx", "maxflow", "scipy", "dp"]:
            cut = solve(net, solver)
            assert cut.flow_value == pytest.approx(flow, rel=1e-6), (formulation, solver)
            np.testing.assert_array_equal(cut.source_side[0].astype(int), side)
        a = align_costs(HAND, eta=2.0, formulation=formulation, solver="networkx")
        np.testing.assert_array_equal(a.shift[0], shift)
        np.testing.assert_array_equal(a.cuts_per_column, [[1, 1]])
    paper = align_costs(HAND, eta=2.0, formulation="paper")
    np.testing.assert_array_equal(paper.local_frame, [[0, -1]])  # frame 2 of a 2-frame reference
    np.testing.assert_array_equal(paper.local_cost, [[0.1, np.inf]])
    np.testing.assert_array_equal(paper.best_ref, [0, -1])
    longer = align_costs(HAND, eta=2.0, formulation="paper", ref_lengths=[3])
    np.testing.assert_array_equal(longer.local_frame, [[0, 2]])
    np.testing.assert_array_equal(longer.local_cost, [[0.1, 0.4]])
    exact = align_costs(HAND, eta=2.0, formulation="exact")
    np.testing.assert_array_equal(exact.local_frame, [[0, 1]])
    np.testing.assert_array_equal(exact.score, [0.1, 0.5])


def test_hand_case_along_references_is_the_same():
    """The same two columns stacked along i (N = 2, m = 1) instead of j: the i-occlusion
    edges have the same form, so the same flows (0.65 paper, 0.95 exact) and labels."""
    stacked = HAND.transpose(1, 0, 2)  # (2, 1, 3)
    for formulation, flow in [("paper", 0.65), ("exact", 0.95)]:
        for solver in ["networkx", "maxflow", "scipy"]:
            cut = solve(build_network(stacked, 2.0, formulation), solver)
            assert cut.flow_value == pytest.approx(flow, rel=1e-6)
        a = align_costs(stacked, eta=2.0, formulation=formulation)
        b = align_costs(HAND, eta=2.0, formulation=formulation)
        np.testing.assert_array_equal(a.shift[:, 0], b.shift[0])


# A paper-graph min cut that cuts a column twice (N = 1, m = 4, K = 5, eta = 1).
DOUBLE = np.array([[
    [2.0, 1.0, 0.2, 0.1, 0.0],
    [0.1, 0.2, 0.1, 0.2, 0.0],
    [0.0, 0.0, 0.1, 0.0, 0.1],
    [0.0, 0.0, 1.0, 0.0, 1.0],
]])


def test_paper_graph_can_cut_a_column_twice():
    """Worked out by hand (eta = 1). Shift capacities per column (edges 0-1 .. 3-4):
    j0 [1.5, 0.6, 0.15, 0.05], j1 [0.15, 0.15, 0.15, 0.1], j2 [0, 0.05, 0.05, 0.05],
    j3 [0, 0.5, 0.5, 0.5]. Occlusion capacities at levels 1..3 between j and j+1:
    w0 [0.6, 0.15, 0.15], w1 [0.1, 0.1, 0.1], w2 [0, 0.55, 0].

    The surface must drop from high (j0, j1 want label 3) to label 0 at j3. The best
    prefix cut, labels (3, 3, 1, 0): shifts 0.05 + 0.1 + 0.05 + 0 = 0.2, drop 3->1 at
    j1->j2 pays w1 at levels 2, 3 = 0.2, drop 1->0 at j2->j3 pays w2[1] = 0: 0.4.
    The cut with column j2's source side {0, 1, 3} (two shift edges cut, 1->2 and 3->4,
    0.05 each; edge 2->3 runs sink->source, free): j1->j2 pays only level 2 (w1 = 0.1),
    j2->j3 pays levels 1 and 3 of w2, both 0 — level 2 (w2 = 0.55) is never dropped
    there: 0.05 + 0.1 + (0.05 + 0.05) + 0 + 0.1 = 0.35 < 0.4. The exact graph's infinite
    reverse edges make that cut infinite, so its columns are cut once.
    """
    net = build_network(DOUBLE, 1.0, "paper")
    assert brute_force_min_cut(DOUBLE, 1.0, "paper") == pytest.approx(0.35)
    side = np.array([[1, 1, 1, 1, 0], [1, 1, 1, 1, 0], [1, 1, 0, 1, 0], [1, 0, 0, 0, 0]], bool)
    assert net.cut_capacity(side[None]) == pytest.approx(0.35)
    assert labelling_energy(net, np.array([[3, 3, 1, 0]])) == pytest.approx(0.4)
    sol = chain_dp(net.shift[0], net.occ_j[0], "paper")
    assert sol.value == pytest.approx(0.4) and not sol.certified
    np.testing.assert_array_equal(sol.labels, [3, 3, 1, 0])
    assert chain_min_cut_value(net.shift[0], net.occ_j[0], "paper") == pytest.approx(0.35)
    for solver in ["networkx", "maxflow", "scipy", "dp"]:
        cut = solve(net, solver)
        assert cut.flow_value == pytest.approx(0.35, rel=1e-6), solver
        assert net.cut_capacity(cut.source_side) == pytest.approx(0.35, rel=1e-6)
    assert solve(net, "dp").solver == "dp->maxflow"  # the certificate failed, so it fell back
    a = align_costs(DOUBLE, eta=1.0, formulation="paper")
    assert a.double_cut_columns == 1 and a.cuts_per_column[0, 2] == 2

    exact = build_network(DOUBLE, 1.0, "exact")
    assert exact.cut_capacity(side[None]) == np.inf
    want = brute_force_min_cut(DOUBLE, 1.0, "exact")
    for solver in ["networkx", "maxflow", "dp"]:
        cut = solve(exact, solver)
        assert cut.flow_value == pytest.approx(want, rel=1e-9)
        assert (exact.cuts_per_column(cut.source_side) == 1).all()


def test_terminal_edges_pin_only_the_end_nodes():
    """Infinite source/sink edges do not force the surface to a border level: a column whose
    only cheap pair is in the middle is cut there, one whose cheapest pair touches level 0 or
    K-1 is cut there, so every k in [-k_max, k_max] is reachable as a match."""
    C = np.full((1, 3, 5), 1.0)
    C[0, 0, [0, 1]] = 0.1, 0.0  # bottom edge cheapest; its lower-cost endpoint is level 1 (k = -1)
    C[0, 1, [2, 3]] = 0.0, 0.1  # middle edge; lowest endpoint level 2 (k = 0)
    C[0, 2, [3, 4]] = 0.1, 0.0  # top edge; lowest endpoint level 4 (k = +2 = k_max)
    a = align_costs(C, eta=0.0, solver="networkx", ref_lengths=[10])
    np.testing.assert_array_equal(a.shift[0], [-1, 0, 2])
    C[0, 0, [0, 1]] = 0.0, 0.1
    a = align_costs(C, eta=0.0, solver="networkx", ref_lengths=[10])
    assert a.shift[0, 0] == -2  # = -k_max: the bottom node itself can be the match


def test_flat_cut_bounds_the_min_cut():
    rng = np.random.default_rng(5)
    for formulation in ["paper", "exact"]:
        C = rng.random((2, 6, 7)) * 2
        net = build_network(C, 0.5, formulation)
        flat = min(net.cut_capacity(prefix_source_side(np.full((2, 6), a), 7)) for a in range(6))
        assert flat == pytest.approx(net.cut_bound)
        assert solve(net, "networkx").flow_value <= net.cut_bound + 1e-12 < net.infinity


@pytest.mark.parametrize(
    "cost, eta, formulation, match",
    [
        (np.ones((1, 3, 4)), 0.01, "paper", "K = 4"),
        (np.ones((1, 3, 1)), 0.01, "paper", "k_max = 0"),
        (np.ones((3, 3)), 0.01, "paper", "shape"),
        (np.ones((0, 3, 3)), 0.01, "paper", "empty"),
        (np.full((1, 2, 3), np.nan), 0.01, "paper", "NaN"),
        (-np.ones((1, 2, 3)), 0.01, "paper", "negative"),
        (np.ones((1, 2, 3)), -1.0, "paper", "eta"),
        (np.ones((1, 2, 3)), float("nan"), "paper", "eta"),
        (np.ones((1, 2, 3)), 0.01, "ishikawa", "formulation"),
    ],
)
def test_bad_networks_are_named(cost, eta, formulation, match):
    with pytest.raises(NetworkError, match=match):
        build_network(cost, eta, formulation)
