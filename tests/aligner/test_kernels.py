"""The compiled chain DPs equal their numpy twins bit for bit, and max flow in value."""
from __future__ import annotations

import numpy as np
import pytest

from aligner import kernels
from aligner.align import align_costs
from aligner.costs import cost_volume
from aligner.dp import _check, chain_energy, chain_min_cut_value
from aligner.network import build_network, labelling_energy
from aligner.solvers import DP_NUMPY_MIN_LEVELS, resolve_solver, solve, solve_maxflow
from aligner.velocity import chain_dp as velocity_chain_dp
from aligner.velocity import chain_energy as velocity_energy
from aligner.velocity_network import build_velocity_graph, solve_velocity_graph

pytestmark = pytest.mark.skipif(not kernels.HAVE_NUMBA, reason="needs numba (the compiled side)")


def _route_volume(rng: np.random.Generator, N: int, m: int, k_max: int, D: int = 32) -> np.ndarray:
    """Costs made like real ones: runs along one smooth route at their own speeds."""
    places = 2 * m + 2 * k_max
    world = np.maximum(np.cumsum(rng.standard_normal((places, D)), axis=0) * 0.3, 0) + 0.1
    runs = []
    for _ in range(N + 1):
        speed = np.clip(1 + 0.4 * np.sin(np.arange(m) / 15 + rng.uniform(0, 6)), 0, None)
        pos = np.clip(np.cumsum(speed).astype(int), 0, places - 1)
        runs.append((world[pos] + 0.2 * rng.random((m, D))).astype(np.float32))
    return cost_volume(runs[0], runs[1:], k_max)


def _volumes():
    rng = np.random.default_rng(16)
    for _ in range(300):  # small uniform noise: the paper graph's certificate fails on some
        m, K = int(rng.integers(1, 8)), int(rng.choice([3, 5, 7]))
        yield "random", rng.random((1, m, K)), float(rng.choice([0.01, 0.3, 1.0, 5.0, 20.0, np.inf]))
    for _ in range(150):  # costs on a coarse grid: paths tie, and the labels follow the tie rule of both
        m, K = int(rng.integers(2, 12)), int(rng.choice([3, 5, 9]))
        yield "ties", np.round(rng.random((1, m, K)) * 4) / 4, float(rng.choice([0.5, 1.0, 2.0, np.inf]))
    for m, k in [(60, 3), (150, 8), (300, 20)]:
        yield "route", _route_volume(rng, 1, m, k), 0.01


@pytest.mark.parametrize("formulation", ["paper", "exact"])
def test_compiled_chain_dp_equals_numpy_twin_and_max_flow(formulation):
    uncertified = 0
    for kind, C, eta in _volumes():
        net = build_network(C, eta, formulation)
        sh, oc, inf = _check(net.shift[0], net.occ_j[0], formulation)
        exact = formulation == "exact"
        g1, l1, v1, c1 = kernels.chain_dp(sh, oc, inf, exact)
        g2, l2, v2, c2 = kernels.chain_dp_numpy(sh, oc, inf, exact)
        np.testing.assert_array_equal(g1, g2)
        np.testing.assert_array_equal(l1, l2)
        assert (v1, c1) == (v2, c2), kind
        # the labels' energy is the DP's value, by the formula and as a cut of the network
        assert chain_energy(l1, sh, oc, formulation) == pytest.approx(v1, rel=1e-12, abs=1e-12)
        if np.isfinite(eta):
            assert labelling_energy(net, l1[None]) == pytest.approx(v1, rel=1e-9, abs=1e-12)
        flow = solve_maxflow(net).flow_value
        if c1:
            assert v1 == pytest.approx(flow, rel=1e-9, abs=1e-12), kind
        else:
            uncertified += 1
            r1 = kernels.chain_sweeps(g1.copy(), sh, oc, inf, v1, 10_000)
            r2 = kernels.chain_sweeps_numpy(g2.copy(), sh, oc, inf, v2, 10_000)
            assert r1 == r2 and r1[1]
            assert r1[0] == pytest.approx(flow, rel=1e-9, abs=1e-12)
            assert chain_min_cut_value(sh, oc, formulation) == r1[0]
    assert formulation == "exact" or uncertified > 0  # the sweeps were exercised


def test_uncoupled_dp_equals_max_flow_and_the_numpy_twin(monkeypatch):
    rng = np.random.default_rng(3)
    C = _route_volume(rng, 3, 120, 6)
    for formulation in ["paper", "exact"]:
        dp = align_costs(C, eta=0.01, formulation=formulation, couple_references=False, solver="dp")
        mf = align_costs(C, eta=0.01, formulation=formulation, couple_references=False, solver="maxflow")
        assert dp.solver == "dp" and mf.solver == "maxflow"
        assert dp.flow_value == pytest.approx(mf.flow_value, rel=1e-9)
        monkeypatch.setattr(kernels, "HAVE_NUMBA", False)
        twin = align_costs(C, eta=0.01, formulation=formulation, couple_references=False, solver="dp")
        monkeypatch.setattr(kernels, "HAVE_NUMBA", True)
        np.testing.assert_array_equal(dp.shift, twin.shift)
        assert dp.flow_value == twin.flow_value


def test_velocity_dp_compiled_equals_numpy_and_max_flow_on_route_costs(monkeypatch):
    rng = np.random.default_rng(5)
    for m, K in [(80, 9), (200, 15)]:
        u = _route_volume(rng, 2, m, K // 2)
        u = u - u.min()
        centre = np.arange(m)
        v = np.full(m - 1, 1.0) + 0.3 * rng.random(m - 1)
        res = velocity_chain_dp(u, centre, v, 0.5, 4)
        monkeypatch.setattr(kernels, "HAVE_NUMBA", False)
        twin = velocity_chain_dp(u, centre, v, 0.5, 4)
        monkeypatch.setattr(kernels, "HAVE_NUMBA", True)
        np.testing.assert_array_equal(res.labels, twin.labels)
        np.testing.assert_array_equal(res.value, twin.value)
        labels, energy = solve_velocity_graph(build_velocity_graph(u, centre, v, 0.5, 4), "maxflow")
        assert energy == pytest.approx(float(res.value.sum()), rel=1e-9)
        for b in range(2):
            assert velocity_energy(labels[b], u[b], centre, v, 0.5, 4) == pytest.approx(res.value[b], rel=1e-9)


def test_auto_takes_the_faster_solver_by_size(monkeypatch):
    assert resolve_solver("auto", 1, 11) == "dp"
    assert resolve_solver("auto", 3, 101) == "maxflow"
    monkeypatch.setattr(kernels, "HAVE_NUMBA", False)  # the numpy DP loses to PyMaxflow at small K
    assert resolve_solver("auto", 1, 11) == "maxflow"
    assert resolve_solver("auto", 1, DP_NUMPY_MIN_LEVELS + 2) == "dp"
    C = np.random.default_rng(0).random((1, 30, 11))
    assert solve(build_network(C), "auto").solver == "maxflow"
    assert resolve_solver("dp", 1, 11) == "dp"  # asked for by name: always the DP


def test_an_oversized_network_is_refused_before_allocation(monkeypatch):
    import maxflow

    from aligner import align, network
    from aligner.align import AlignError
    from aligner.network import NetworkError, check_memory, estimate_memory

    # St Lucia x 100: ~400 GiB for the paper graph, refused on an 8 GiB machine
    with pytest.raises(NetworkError, match=r"\(N, m, K\) = \(100, 20000, 201\).*GiB.*available"):
        check_memory((100, 20000, 201), "paper", "maxflow", available=8 * 2**30)
    assert check_memory((5, 900, 101), "paper", "maxflow", available=8 * 2**30) == estimate_memory((5, 900, 101))
    assert estimate_memory((1, 900, 101), solver="dp") < estimate_memory((1, 900, 101), solver="maxflow")

    def no_graph(*args, **kwargs):
        raise AssertionError("the graph was allocated")

    monkeypatch.setattr(maxflow, "GraphFloat", no_graph)
    monkeypatch.setattr(network, "available_memory", lambda: 10_000)
    C = np.random.default_rng(0).random((2, 40, 5))
    with pytest.raises(NetworkError, match="needs ~.*available"):
        solve_maxflow(build_network(C))
    # align(): refused from the sizes alone, before the cost volume
    import sys

    monkeypatch.setattr(sys.modules["aligner.align"], "cost_volume", no_graph)
    d = np.random.default_rng(1).random((40, 16)).astype(np.float32)
    with pytest.raises(AlignError, match="needs ~"):
        align(d, [d, d], formulation="paper", k_max=2)


def test_velocity_chain_kernel_equals_its_numpy_twin_and_the_formula():
    """Forward + backtrack compiled (int8 choices, padded branch-free levels) = the numpy twin, bit for bit."""
    rng = np.random.default_rng(11)
    infeasible = 0
    for trial in range(300):
        B, m, K = int(rng.integers(1, 4)), int(rng.integers(1, 30)), int(rng.integers(1, 25))
        u = rng.random((B, m, K)) * 3
        if trial % 7 == 0:
            u = np.round(u)  # exact ties between advances and between levels
        delta = rng.integers(-3, 5, max(m - 1, 0))
        lo = int(rng.integers(-2, 2))
        ds = np.arange(lo, lo + int(rng.integers(1, 7)))
        pen = rng.random((B, max(m - 1, 0), len(ds))) * rng.choice([0.0, 1.0, 4.0])
        l1, v1 = kernels.velocity_chain(u, delta, ds, pen)
        l2, v2 = kernels.velocity_chain_numpy(u, delta, ds, pen)
        np.testing.assert_array_equal(v1, v2)
        ok = np.isfinite(v1)
        infeasible += int((~ok).sum())
        np.testing.assert_array_equal(l1[ok], l2[ok])
        D, _ = kernels.velocity_forward(u, delta, ds, pen)
        np.testing.assert_array_equal(v1, D.min(axis=1))
        for b in np.flatnonzero(ok):  # the labels reach the value by the formula
            lab = l1[b]
            assert ((lab >= 0) & (lab < K)).all()
            d = np.diff(lab) + delta
            n = d - ds[0]
            assert ((n >= 0) & (n < len(ds))).all()
            energy = u[b, np.arange(m), lab].sum() + pen[b, np.arange(m - 1), n].sum()
            assert energy == pytest.approx(v1[b], rel=1e-12, abs=1e-12)
    assert infeasible > 0  # chains with no labelling in the bounds were exercised
    # more than 127 advances: the choices no longer fit a byte
    u = rng.random((1, 40, 300))
    ds = np.arange(0, 200)
    pen = rng.random((1, 39, 200))
    l1, v1 = kernels.velocity_chain(u, np.ones(39, dtype=np.int64), ds, pen)
    l2, v2 = kernels.velocity_chain_numpy(u, np.ones(39, dtype=np.int64), ds, pen)
    np.testing.assert_array_equal(l1, l2)
    np.testing.assert_array_equal(v1, v2)


def test_velocity_kernel_padding_and_passes_equal_the_twin():
    """Levels padded to whole vectors, five advances per pass: every level count around
    a vector, one pass and several (the running best kept between passes), advances whose
    predecessors lie past the band (clamped offsets), infinite unaries and ties."""
    rng = np.random.default_rng(23)
    for K in range(1, 10):
        for nd in [1, 4, 5, 6, 10, 11]:
            B, m = 2, 12
            u = np.round(rng.random((B, m, K)) * 2)  # ties between advances and levels
            u[rng.random(u.shape) < 0.1] = np.inf  # nodes no labelling may use
            delta = rng.integers(-K - 3, K + nd + 3, m - 1)  # some with no predecessor at all
            ds = np.arange(-1, nd - 1)
            pen = np.round(rng.random((B, m - 1, nd)) * 2)
            D1, b1 = kernels.velocity_forward(u, delta, ds, pen)
            D2, b2 = kernels.velocity_forward_numpy(u, delta, ds, pen)
            np.testing.assert_array_equal(D1, D2)
            np.testing.assert_array_equal(b1, b2)
            l1, v1 = kernels.velocity_chain(u, delta, ds, pen)
            l2, v2 = kernels.velocity_chain_numpy(u, delta, ds, pen)
            np.testing.assert_array_equal(v1, v2)
            ok = np.isfinite(v1)
            np.testing.assert_array_equal(l1[ok], l2[ok])
    # a feasible chain through several passes: the labels are the twin's and reach the value
    u = rng.random((3, 50, 7))
    ds = np.arange(0, 13)
    pen = rng.random((3, 49, 13))
    l1, v1 = kernels.velocity_chain(u, np.full(49, 6), ds, pen)
    l2, v2 = kernels.velocity_chain_numpy(u, np.full(49, 6), ds, pen)
    assert np.isfinite(v1).all()
    np.testing.assert_array_equal(l1, l2)
    np.testing.assert_array_equal(v1, v2)


@pytest.mark.parametrize("wide", [False, True])
def test_velocity_twin_layouts_equal_the_kernel(monkeypatch, wide):
    """The twin's two layouts (narrow columns: argmin over the advances; wide: the minimum
    over the middle axis and its first index by weights) and its two ways of reading the
    previous column (a sliding window for consecutive advances, a gather for others) give
    the kernel's values and choices bit for bit: ties, infinite unaries, steps past the band."""
    monkeypatch.setattr(kernels, "TWIN_WIDE_COLUMN", 0 if wide else 10**12)
    rng = np.random.default_rng(31 + wide)
    for trial in range(40):
        B, m, K = int(rng.integers(1, 4)), int(rng.integers(2, 25)), int(rng.integers(1, 30))
        u = np.round(rng.random((B, m, K)) * 3)
        u[rng.random(u.shape) < 0.05] = np.inf
        if trial % 2:
            ds = np.arange(-1, int(rng.integers(0, 8)))
        else:  # not consecutive: the gather
            ds = np.sort(rng.choice(np.arange(-2, 12), size=int(rng.integers(1, 6)), replace=False))
        delta = rng.integers(-K - 2, K + 4, m - 1)
        pen = np.round(rng.random((B, m - 1, len(ds))) * 2)
        kernels._compiled()  # the compiled kernel itself, not its Python source
        assert hasattr(kernels._velocity_forward_jit, "py_func")
        D1, b1 = kernels._velocity_forward_jit(*kernels._velocity_args(u, delta, ds, pen))
        D2, b2 = kernels.velocity_forward_numpy(u, delta, ds, pen)
        np.testing.assert_array_equal(D1, D2)
        np.testing.assert_array_equal(b1, b2)
        # and the advance-by-advance definition, written out
        D = u[:, 0].copy()
        for j in range(m - 1):
            best = np.full((B, K), np.inf)
            arg = np.zeros((B, K), dtype=np.int16)
            for n, d in enumerate(ds):
                prev = np.arange(K) + int(delta[j]) - int(d)
                ok = (prev >= 0) & (prev < K)
                c = np.full((B, K), np.inf)
                c[:, ok] = D[:, prev[ok]]
                c = c + pen[:, j, n, None]
                better = c < best
                best = np.where(better, c, best)
                arg = np.where(better, d, arg)
            np.testing.assert_array_equal(b2[:, j + 1], arg)
            D = best + u[:, j + 1]
        np.testing.assert_array_equal(D2, D)
