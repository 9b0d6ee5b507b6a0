"""The velocity formulation: exact by DP and by min cut, its windows, eta="auto", its API."""
from __future__ import annotations

import itertools
import os

import numpy as np
import pytest

from aligner import align
from aligner.align import AlignError
from aligner.retime import VARIANTS, RetimeError, retime
from aligner import smoothness
from aligner.smoothness import ETA_GRID, FOLDS, WEIGHT_MIN, data_weight, evidence_eta, held_out, select_eta
from aligner.velocity_align import PICK_WINDOW, realised_velocity, sequence_score
from aligner.velocity import VelocityError, chain_dp, chain_energy, expected_velocity
from aligner.velocity_network import build_velocity_graph, solve_velocity_graph
from aligner.windows import band_from_path, coarse_costs, unit_rows


def _random_chain(rng: np.random.Generator):
    m, K = int(rng.integers(1, 5)), int(rng.integers(2, 5))
    u = rng.random((m, K)) * 2
    centre = np.cumsum(rng.integers(0, 3, m))
    v = rng.random(max(m - 1, 0)) * 3
    return u, centre, v, float(rng.random() * 2), int(rng.integers(2, 5)), int(rng.integers(-1, 1))


def _brute_force(u, centre, v, eta, d_max, d_min):
    m, K = u.shape
    return min(chain_energy(np.array(lab), u, centre, v, eta, d_max, d_min) for lab in itertools.product(range(K), repeat=m))


def test_dp_and_min_cut_equal_brute_force_on_tiny_chains():
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(150):
        u, c, v, eta, d_max, d_min = _random_chain(rng)
        best = _brute_force(u, c, v, eta, d_max, d_min)
        if not np.isfinite(best):
            with pytest.raises(VelocityError, match="no labelling"):
                chain_dp(u, c, v, eta, d_max, d_min)
            continue
        dp = chain_dp(u, c, v, eta, d_max, d_min)
        assert dp.value[0] == pytest.approx(best, abs=1e-9)
        assert chain_energy(dp.labels[0], u, c, v, eta, d_max, d_min) == pytest.approx(best, abs=1e-9)
        graph = build_velocity_graph(u, c, v, eta, d_max, d_min)
        for solver in ("maxflow", "networkx"):
            labels, energy = solve_velocity_graph(graph, solver)
            assert energy == pytest.approx(best, abs=1e-7)
            assert chain_energy(labels[0], u, c, v, eta, d_max, d_min) == pytest.approx(best, abs=1e-7)
        checked += 1
    assert checked > 100


def test_batched_chains_and_one_joint_graph_equal_the_chains_one_by_one():
    rng = np.random.default_rng(1)
    B, m, K = 4, 30, 9
    u = rng.random((B, m, K))
    centre = np.stack([np.cumsum(rng.integers(0, 3, m)) for _ in range(B)])
    v = rng.random((B, m - 1)) * 2
    eta = np.array([0.0, 0.3, 1.0, 3.0])
    batch = chain_dp(u, centre, v, eta, 5)
    for b in range(B):
        one = chain_dp(u[b], centre[b], v[b], eta[b], 5)
        assert batch.value[b] == pytest.approx(one.value[0])
        np.testing.assert_array_equal(batch.labels[b], one.labels[0])
    labels, energy = solve_velocity_graph(build_velocity_graph(u, centre, v, eta, 5), "maxflow")
    assert energy == pytest.approx(batch.value.sum(), rel=1e-9)
    for b in range(B):
        assert chain_energy(labels[b], u[b], centre[b], v[b], eta[b], 5) == pytest.approx(batch.value[b], rel=1e-9)


def test_a_drifting_shift_costs_nothing_at_the_right_velocity():
    # double speed: the matched frame advances 2 per test frame; the shift k = r - j drifts
    m, n = 40, 90
    u = np.ones((m, n))
    u[np.arange(m), 2 * np.arange(m) + 5] = 0.0
    flat = np.zeros(m, dtype=np.int64)
    right = chain_dp(u, flat, 2.0, 1.0, 6)
    assert right.value[0] == pytest.approx(0.0)
    np.testing.assert_array_equal(right.labels[0], 2 * np.arange(m) + 5)
    # the shift prior of the paper's graphs is the velocity prior at v = 1: it pays every step
    assert chain_dp(u, flat, 1.0, 1.0, 6).value[0] > 10.0


def test_expected_velocity_is_the_local_slope():
    centre = np.concatenate([np.arange(0, 40, 2), np.full(20, 38), 38 + np.arange(20)])
    v = expected_velocity(centre, 3)
    assert v.shape == (59,)
    assert v[5] == pytest.approx(2.0) and v[30] == pytest.approx(0.0) and v[50] == pytest.approx(1.0)


def test_coarse_costs_normalise_rows_and_columns():
    rng = np.random.default_rng(2)
    t, r = unit_rows(rng.normal(size=(50, 32))), unit_rows(rng.normal(size=(70, 32)))
    cc = coarse_costs(t, r)
    assert cc.stride == 1 and cc.z.shape == (50, 70)
    # each term is a robust z-score: medians over rows and columns are ~0
    assert abs(np.median(cc.z)) < 0.5
    # a few test frames: no column statistics, the row term counts twice
    few = coarse_costs(t[:3], r)
    c = 1.0 - t[:3] @ r.T
    row = (c - np.median(c, axis=1, keepdims=True))
    assert np.all(np.sign(few.z) == np.sign(row)) and np.isfinite(few.z).all()
    # long sequences are subsampled so the coarse problem stays ~400 frames
    assert coarse_costs(unit_rows(rng.normal(size=(1200, 8))), unit_rows(rng.normal(size=(900, 8)))).stride == 3


def test_band_follows_the_coarse_path_and_stays_monotone():
    band = band_from_path(np.array([0, 2, 2, 5, 9]), 4, 20, 40)
    assert band.centre.shape == (20,) and (np.diff(band.centre) >= 0).all()
    assert band.centre[0] == 2 and band.centre[-1] == 38 and band.half_width >= 10


def test_held_out_folds_partition_the_frames():
    masks = [held_out(100, f) for f in range(FOLDS)]
    assert (np.sum(masks, axis=0) == 1).all()


def test_eta_auto_picks_a_good_eta_without_labels():
    # a noisy chain with a varying velocity: the pick must be as good as the grid's median
    rng = np.random.default_rng(3)
    m, n = 150, 260
    truth = np.cumsum(np.where(np.arange(m) % 50 < 25, 1, 2))[:m]
    u = rng.normal(size=(m, n))
    u[np.arange(m), truth] -= 2.5
    u -= u.min()
    flat = np.zeros(m, dtype=np.int64)
    frames = np.broadcast_to(np.arange(n), (m, n))
    eta, hits = select_eta(u, frames, lambda U, E: chain_dp(U, flat, 1.5, E, 6).labels)
    assert set(hits) == set(ETA_GRID) and eta in ETA_GRID
    acc = {e: np.mean(np.abs(chain_dp(u, flat, 1.5, e, 6).labels[0] - truth) <= 2) for e in ETA_GRID}
    assert acc[eta] >= np.median(list(acc.values()))
    assert acc[eta] > 0.8


def _evidence_pick(u: np.ndarray, v: float, d_max: int = 6) -> float:
    flat = np.zeros(len(u), dtype=np.int64)
    return evidence_eta(u, np.arange(d_max + 1), v, lambda lam: chain_dp(
        np.broadcast_to(u - u.min(), (len(lam),) + u.shape), flat, v, lam, d_max))


def _noisy_chain(rng: np.random.Generator, truth: np.ndarray, n: int, contrast: float) -> np.ndarray:
    u = rng.normal(size=(len(truth), n))
    u[np.arange(len(truth)), truth] -= contrast
    return u


def test_evidence_trusts_neighbours_more_the_weaker_the_frames_and_the_steadier_the_run():
    rng = np.random.default_rng(11)
    m, n = 200, 420
    steady = np.cumsum(np.full(m, 2))[:m] - 2
    # an uneven walk: advances of 1, 2 or 3 frames, 2 on average
    uneven = np.cumsum(rng.integers(1, 4, m)) - 1
    weak = _evidence_pick(_noisy_chain(rng, uneven, n * 2, 1.5), 2.0)
    strong = _evidence_pick(_noisy_chain(rng, uneven, n * 2, 6.0), 2.0)
    # stop and go: the advance jumps between 0 and 4, far from the expected 2 every frame
    jerky = np.cumsum(np.where(np.arange(m) % 20 < 10, 0, 4))[:m]
    rough = _evidence_pick(_noisy_chain(rng, jerky, n, 6.0), 2.0)
    rigid = _evidence_pick(_noisy_chain(rng, steady, n, 6.0), 2.0)
    assert weak[0] > strong[0] >= rough[0] and rough[0] <= 0.5 and rigid[0] == max(ETA_GRID)
    assert set(weak[1]) == set(ETA_GRID)
    # and what it picks is right: on the weak steady chain the pick is within 2 frames far
    # more often than the roughest candidate
    u = _noisy_chain(np.random.default_rng(12), steady, n, 1.2)
    flat = np.zeros(m, dtype=np.int64)
    acc = {e: np.mean(np.abs(chain_dp(u - u.min(), flat, 2.0, e, 6).labels[0] - steady) <= 2) for e in ETA_GRID}
    pick = _evidence_pick(u, 2.0)[0]
    assert acc[pick] >= max(acc.values()) - 0.05 and acc[pick] > acc[min(ETA_GRID)] + 0.2


def test_evidence_weights_a_slow_runs_frames_by_the_ground_they_cover():
    assert data_weight(0.5) == 0.5 and data_weight(np.array([0.25, 0.75])) == 0.5
    assert data_weight(1.0) == data_weight(3.0) == 1.0 and data_weight(np.array([])) == 1.0
    assert data_weight(0.0) == WEIGHT_MIN


def test_evidence_does_not_count_repeated_frames_twice(monkeypatch):
    # every frame twice (half speed) with the repeats sharing their errors, as a slow run's
    # frames do: counted as independent looks they outweigh the prior and the evidence picks
    # a chain rough enough to follow the shared errors
    def accuracy_of_pick(weighted: bool, seed: int) -> float:
        rng = np.random.default_rng(seed)
        m = 150
        truth = np.cumsum(rng.integers(0, 3, m))
        u = rng.normal(size=(m, int(truth[-1]) + 20))
        u[np.arange(m), truth] -= 1.5
        u, truth = np.repeat(u, 2, axis=0), np.repeat(truth, 2)
        with monkeypatch.context() as mp:
            if not weighted:
                mp.setattr(smoothness, "data_weight", lambda v: 1.0)
            eta = _evidence_pick(u, 0.5)[0]
        labels = chain_dp(u - u.min(), np.zeros(len(u), dtype=np.int64), 0.5, eta, 6).labels[0]
        return float(np.mean(np.abs(labels - truth) <= 2))

    weighted = np.array([accuracy_of_pick(True, s) for s in range(20)])
    unweighted = np.array([accuracy_of_pick(False, s) for s in range(20)])
    assert (weighted > unweighted).sum() > 2 * (weighted < unweighted).sum()
    assert weighted.mean() > unweighted.mean() + 0.003


def test_realised_velocity_is_the_median_slope_not_the_end_to_end_one():
    path = np.concatenate([np.arange(0, 200, 2), 200 + np.arange(1, 21) * 6])  # runs away at the end
    assert realised_velocity(path) == pytest.approx(2.0)
    assert realised_velocity(np.repeat(np.arange(100), 2)) == pytest.approx(0.5, abs=0.03)
    assert realised_velocity(np.array([7])) == 1.0


def test_sequence_score_averages_each_chain_over_its_window_and_keeps_outside_frames_out():
    z = np.array([[0.0, 1.0, 2.0, 3.0, np.inf, 5.0], [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]])
    s = sequence_score(z, window=3)
    np.testing.assert_allclose(s[0, :4], [0.5, 1.0, 2.0, 2.5])
    assert s[0, 4] == np.inf and s[0, 5] == 5.0  # the window's finite frames only
    np.testing.assert_allclose(s[1], 1.0)
    # one cheap frame in an otherwise bad chain does not win the pick over a steady chain
    bad = np.full(40, 1.5)
    bad[20] = -3.0
    s = sequence_score(np.stack([bad, np.zeros(40)]), PICK_WINDOW)
    assert s[0, 20] > s[1, 20]


def test_default_finds_half_speed():
    rng = np.random.default_rng(13)
    place = _route(rng, 200)
    ref = place + rng.normal(size=place.shape)
    idx = retime(200, "half_speed")
    test = place[idx] + rng.normal(size=(len(idx), place.shape[1]))
    a = align(test, [ref], formulation="velocity")
    assert a.info["velocity_per_reference"][0] == pytest.approx(0.5, abs=0.05)
    assert np.mean(np.abs(a.best_frame - idx) <= 2) > 0.95


def test_retimed_variants_are_exact_and_deterministic():
    for name in VARIANTS:
        a, b = retime(200, name), retime(200, name)
        np.testing.assert_array_equal(a, b)
        assert a.min() >= 0 and a.max() < 200 and (np.diff(a) >= 0).all()
    assert len(retime(200, "double_speed")) == 100 and len(retime(200, "half_speed")) == 400
    sg = np.diff(retime(200, "stop_and_go"))
    assert (sg == 0).sum() > 10 and (sg > 1).any()  # repeated and skipped stretches
    assert retime(200, "offset")[0] > 0
    with pytest.raises(RetimeError, match="unknown"):
        retime(200, "teleport")
    with pytest.raises(RetimeError, match="at least 10"):
        retime(3, "offset")


def _route(rng: np.random.Generator, n: int, dim: int = 64) -> np.ndarray:
    # a smooth random walk of descriptors: neighbouring places look alike
    steps = rng.normal(size=(n, dim))
    return np.cumsum(steps, axis=0) + 3 * rng.normal(size=(n, dim))


def test_default_aligns_a_double_speed_run_that_the_paper_window_cannot_reach():
    rng = np.random.default_rng(4)
    place = _route(rng, 300)
    ref = place + rng.normal(size=place.shape)
    idx = retime(300, "double_speed")[:120]
    test = place[idx] + rng.normal(size=(len(idx), place.shape[1]))
    a = align(test, [ref], formulation="velocity")
    assert a.formulation == "velocity" and a.info["eta"] == "auto"
    assert a.info["velocity_per_reference"][0] == pytest.approx(2.0, abs=0.1)
    assert np.mean(np.abs(a.best_frame - idx) <= 2) > 0.95
    paper = align(test, [ref], formulation="paper", eta=0.01, k_max=5)
    assert np.mean(np.abs(paper.best_frame - idx) <= 2) < 0.2


def test_every_order_of_the_references_gives_the_same_matches():
    rng = np.random.default_rng(5)
    place = _route(rng, 200)
    refs = [place + s * rng.normal(size=place.shape) for s in (1.0, 2.0, 3.0)]
    test = place[retime(200, "variable_speed")] + rng.normal(size=(len(retime(200, "variable_speed")), 64))
    base = align(test, refs, formulation="velocity")
    for order in itertools.permutations(range(3)):
        a = align(test, [refs[i] for i in order], formulation="velocity")
        np.testing.assert_array_equal(np.asarray(order)[a.best_ref], base.best_ref)
        np.testing.assert_array_equal(a.best_frame, base.best_frame)
        np.testing.assert_array_equal(a.score, base.score)
        np.testing.assert_array_equal(a.local_frame, base.local_frame[list(order)])


def test_references_matched_on_threads_give_the_serial_bits():
    """align_velocity matches the references on threads; any thread count gives the same
    arrays and the same per-reference choices as one thread."""
    from aligner.velocity_align import align_velocity

    rng = np.random.default_rng(8)
    place = _route(rng, 160)
    refs = [place + s * rng.normal(size=place.shape) for s in (1.0, 2.0, 2.5)]
    test = place[retime(160, "stop_and_go")] + rng.normal(size=(len(retime(160, "stop_and_go")), 64))
    one = align_velocity(test, refs, threads=1)
    for threads in (2, 3):
        many = align_velocity(test, refs, threads=threads)
        for name in ("best_ref", "best_frame", "score", "local_frame", "local_cost"):
            np.testing.assert_array_equal(getattr(many, name), getattr(one, name))
        assert many.info["eta_per_reference"] == one.info["eta_per_reference"]


def test_backward_reference_and_fixed_velocity():
    rng = np.random.default_rng(6)
    place = _route(rng, 150)
    ref = (place + rng.normal(size=place.shape))[::-1]  # driven the other way
    test = place[:100] + rng.normal(size=(100, 64))
    a = align(test, [ref], direction="backward", formulation="velocity")
    assert np.mean(np.abs(a.best_frame - (149 - np.arange(100))) <= 2) > 0.95
    b = align(test, [place + rng.normal(size=place.shape)], velocity=1.0, eta=0.5, formulation="velocity")
    assert b.info["velocity_per_reference"] == [1.0] and b.info["eta_per_reference"] == [0.5]


def test_the_maxflow_solver_gives_the_dp_s_matches():
    rng = np.random.default_rng(7)
    place = _route(rng, 120)
    refs = [place + rng.normal(size=place.shape) for _ in range(2)]
    test = place[retime(120, "stop_and_go")] + rng.normal(size=(len(retime(120, "stop_and_go")), 64))
    dp = align(test, refs, eta=1.0, formulation="velocity")
    mf = align(test, refs, eta=1.0, solver="maxflow", formulation="velocity")
    assert mf.solver == "maxflow"
    # the same optimum; the labelling may differ only where two labellings tie
    assert np.mean(dp.local_frame == mf.local_frame) > 0.98


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(formulation="paper", eta="auto"), "need formulation='velocity'"),
        (dict(formulation="exact", k_max="auto"), "need formulation='velocity'"),
        (dict(eta=float("inf")), "finite"),
        (dict(eta=-1.0), "eta must be in"),
        (dict(k_max="wide"), "k_max must be 'auto'"),
        (dict(velocity=0.0), "velocity must be a number in"),
        (dict(direction="sideways"), "direction must be one of"),
        (dict(solver="scipy"), "does not solve formulation='velocity'"),
        (dict(couple_references=True), "independently"),
        (dict(formulation="paper", velocity=2.0), "formulation='velocity' only"),
        (dict(formulation="dual"), "unknown formulation"),
    ],
)
def test_bad_velocity_arguments_fail_before_any_work(kwargs, match):
    d = np.ones((20, 8), dtype=np.float32)
    with pytest.raises(AlignError, match=match):
        align(d, [d], **{"formulation": "velocity", **kwargs})


def test_compiled_kernel_equals_its_numpy_twin_bit_for_bit():
    from aligner import kernels

    rng = np.random.default_rng(8)
    for _ in range(20):
        B, m, K = int(rng.integers(1, 4)), int(rng.integers(1, 40)), int(rng.integers(1, 30))
        u = rng.random((B, m, K))
        delta = rng.integers(0, 3, max(m - 1, 0))
        ds = np.arange(int(rng.integers(-1, 1)), int(rng.integers(1, 6)))
        pen = rng.random((B, max(m - 1, 0), len(ds)))
        D1, b1 = kernels.velocity_forward(u, delta, ds, pen)
        D2, b2 = kernels.velocity_forward_numpy(u, delta, ds, pen)
        np.testing.assert_array_equal(D1, D2)
        np.testing.assert_array_equal(b1, b2)
    # per-chain centres take the numpy gather path: the same optimum as one chain at a time
    u = rng.random((2, 25, 7))
    centre = np.stack([np.cumsum(rng.integers(0, 3, 25)) for _ in range(2)])
    both = chain_dp(u, centre, 1.0, 0.5, 4)
    for b in range(2):
        assert both.value[b] == pytest.approx(chain_dp(u[b], centre[b], 1.0, 0.5, 4).value[0])


@pytest.mark.skipif(bool(os.environ.get("PLACEMATCH_NO_JIT")), reason="numba disabled: nothing to load")
def test_load_kernels_load_the_machine_code_every_call_uses():
    # align loads the DP's kernel on a thread while frames are decoded: that only helps if
    # it is the specialisation real calls use (one signature after both, not two)
    import subprocess
    import sys

    code = (
        "import numpy as np, sys; import aligner.velocity as v; "
        "assert 'numba' not in sys.modules; "
        "v.load_kernel(); from aligner import kernels; "
        "n = len(kernels._velocity_chain_jit.signatures); "
        "rng = np.random.default_rng(0); "
        "r = v.chain_dp(rng.random((3, 20, 7)), np.arange(20), np.full(19, 1.0), 0.5, d_max=3); "
        "print(n, len(kernels._velocity_chain_jit.signatures), kernels.HAVE_NUMBA)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "1", "True"]


def test_median_is_numpys_to_the_bit():
    """The median the velocity path uses (no numpy.ma import) equals np.median exactly:
    odd and even lengths, either axis, ties, infinities."""
    from aligner.velocity import median

    rng = np.random.default_rng(3)
    for shape in [(1,), (2,), (7,), (8,), (5, 6), (6, 5), (1, 9), (40, 41)]:
        for kind in ("normal", "ties", "inf"):
            a = rng.standard_normal(shape)
            if kind == "ties":
                a = np.round(a * 2) / 2
            elif kind == "inf":
                a.flat[:: 3] = np.inf
            for axis in range(a.ndim):
                want = np.median(a, axis=axis)
                got = median(a, axis)
                assert got.shape == want.shape
                assert np.array_equal(got, want), (shape, kind, axis)


def test_match_reference_reads_the_band_from_the_coarse_matrix_with_band_costs_bits():
    """At stride 1 the fine band comes from the coarse pass's matrix, not from band_cost:
    the same bits band_cost gives for the band the pass chose (forward and backward)."""
    from aligner.costs import band_cost
    from aligner.velocity_align import match_reference

    rng = np.random.default_rng(21)
    world = np.cumsum(rng.standard_normal((300, 24)), axis=0)
    test = unit_rows(world[np.clip(np.cumsum(rng.uniform(0.5, 1.5, 90)).astype(int), 0, 299)] + rng.random((90, 24)))
    ref = unit_rows(world[:120] + rng.random((120, 24)))
    for direction in ("forward", "backward"):
        res = match_reference(test, ref, direction=direction)
        assert res.band.stride == 1
        rows = ref[::-1] if direction == "backward" else ref
        np.testing.assert_array_equal(res.band_cost, band_cost(test, rows, res.band.centre, res.band.half_width))
