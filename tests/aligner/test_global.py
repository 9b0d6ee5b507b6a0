"""The default formulation: its whole-matrix DP (exact, its min-marginals), its sequence
costs (kernel = twin, bit for bit), the pipeline's contracts, and the suite it was chosen on."""
from __future__ import annotations

import itertools
import json
import textwrap
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import aligner
from aligner import global_dp, jit, sequence_costs, suite
from aligner.global_align import align_global, energy_of, global_costs


def _paths(S: int, m: int):
    return itertools.product(range(-1, S), repeat=m)


@pytest.mark.parametrize("seed", range(40))
def test_dp_optimum_and_min_marginals_equal_brute_force(seed):
    rng = np.random.default_rng(seed)
    m = int(rng.integers(1, 5))
    lens = (int(rng.integers(1, 4)), int(rng.integers(1, 3)))
    S = sum(lens)
    c = rng.integers(-20, 20, size=(m, S)).astype(np.int32)
    kw = dict(d_max=int(rng.integers(0, 3)), hidden=int(rng.integers(-10, 10)), jump=int(rng.integers(0, 30)))
    window = int(rng.integers(0, 3))
    energies = {p: global_dp.path_energy(c, lens, np.array(p), **kw) for p in _paths(S, m)}
    with jit.using("never"):
        twin = global_dp.search(c, lens, window=window, candidates=4, **kw)
    with jit.using("always"):
        kernel = global_dp.search(c, lens, window=window, candidates=4, **kw)
    for f in twin.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(twin, f), getattr(kernel, f), err_msg=f)
    assert twin.value == min(energies.values())
    assert global_dp.path_energy(c, lens, twin.state, **kw) == twin.value
    for j in range(m):
        assert twin.hidden_marginal[j] == min(e for p, e in energies.items() if p[j] == -1)
        assert twin.best_marginal[j] == min(e for p, e in energies.items() if p[j] >= 0)
        for b, (lo, n) in enumerate(zip((0, lens[0]), lens)):
            assert twin.block_marginal[b, j] == min(e for p, e in energies.items() if lo <= p[j] < lo + n)
        # the candidates: greedy suppression over the brute-force marginals, lowest
        # (marginal, state) first, each more than `window` from earlier picks in its reference
        marg = {s: min(e for p, e in energies.items() if p[j] == s) for s in range(S)}
        block = [0] * lens[0] + [1] * lens[1]
        left, want = set(range(S)), []
        while left and len(want) < 4:
            t = min(left, key=lambda s: (marg[s], s))
            want.append(t)
            left -= {s for s in left if block[s] == block[t] and abs(s - t) <= window}
        got = [int(s) for s in twin.cand_state[j] if s >= 0]
        assert got == want
        assert twin.cand_marginal[j, : len(got)].tolist() == [marg[s] for s in got]
        assert (twin.cand_state[j, len(got):] == -1).all()
    # the first candidate is the best match state, the second the best "far" one
    np.testing.assert_array_equal(twin.cand_state[:, 0], twin.best_state)
    np.testing.assert_array_equal(twin.cand_marginal[:, 1], twin.far_marginal)


@pytest.mark.parametrize("seed", range(6))
def test_dp_candidates_kernel_equals_twin_past_the_kernels_buffer(seed):
    # many states (the kernel keeps only candidates * (2 * window + 1) of them a frame) and
    # costs from a few values (ties everywhere: the tie rule must be the twin's)
    rng = np.random.default_rng(500 + seed)
    lens = tuple(int(v) for v in rng.integers(20, 150, size=int(rng.integers(1, 4))))
    c = rng.integers(-3, 4, size=(int(rng.integers(5, 40)), sum(lens))).astype(np.int32)
    kw = dict(d_max=int(rng.integers(0, 5)), hidden=int(rng.integers(-4, 4)), jump=int(rng.integers(0, 10)),
              window=int(rng.integers(0, 4)), candidates=int(rng.integers(1, 13)))
    with jit.using("never"):
        twin = global_dp.search(c, lens, **kw)
    with jit.using("always"):
        kernel = global_dp.search(c, lens, **kw)
        # both compiled schedules: the passes at once + marginals on every core, and the serial pass
        serial = global_dp.search(c, lens, parallel=False, **kw)
        parallel = global_dp.search(c, lens, parallel=True, **kw)
    for f in twin.__dataclass_fields__:
        for got in (kernel, serial, parallel):
            np.testing.assert_array_equal(getattr(twin, f), getattr(got, f), err_msg=f)
    assert (twin.cand_state >= 0).all()  # enough states for every rank
    assert (np.diff(twin.cand_marginal, axis=1) >= 0).all()


def test_dp_refuses_what_it_cannot_sum_exactly():
    with pytest.raises(global_dp.GlobalDPError, match="int32"):
        global_dp.search(np.zeros((3, 3)), (3,), d_max=2, hidden=0, jump=0, window=1)
    with pytest.raises(global_dp.GlobalDPError, match="sum to"):
        global_dp.search(np.zeros((3, 3), np.int32), (2,), d_max=2, hidden=0, jump=0, window=1)
    with pytest.raises(global_dp.GlobalDPError, match="d_max"):
        global_dp.search(np.zeros((3, 3), np.int32), (3,), d_max=300, hidden=0, jump=0, window=1)


@pytest.mark.parametrize("seed", range(12))
def test_sequence_filter_kernel_equals_the_direct_taps_twin(seed):
    rng = np.random.default_rng(100 + seed)
    m, n = int(rng.integers(1, 40)), int(rng.integers(1, 40))
    q = rng.integers(-512, 512, size=(m, n)).astype(np.int32)
    half = int(rng.integers(0, 8))
    slopes = tuple(Fraction(x) for x in ("1/2", "3/4", "1", "3/2", "2", "3", "4", "1/4", "0"))[: int(rng.integers(1, 10))]
    with jit.using("never"):
        a = sequence_costs.sequence_filter(q, slopes, half)
    with jit.using("always"):
        b = sequence_costs.sequence_filter(q, slopes, half)
    np.testing.assert_array_equal(a, b)


def test_sequence_filter_is_the_mean_along_the_cheapest_line():
    q = np.full((21, 30), 100, np.int32)
    for t in range(21):  # a line of slope 1/2 through (10, 15), cost 0 on it
        q[t, 15 + (2 * (t - 10) + 2) // 4] = 0
    f = sequence_costs.sequence_filter(q, (Fraction(1, 2), Fraction(1)), 10)
    assert f[10, 15] == 0
    assert f[10, 25] == 100  # far from the line: every line there costs 100


def test_centred_rows_are_overflow_safe_and_scale_free():
    rng = np.random.default_rng(0)
    x = rng.random((20, 16)).astype(np.float32)
    a = sequence_costs.centred_unit(x)
    b = sequence_costs.centred_unit(x * np.float32(1e20))
    np.testing.assert_allclose(a, b, atol=1e-6)
    assert np.isfinite(b).all()
    with pytest.raises(sequence_costs.SequenceCostError, match="NaN"):
        sequence_costs.centred_unit(np.full((3, 4), np.nan))


def _route(rng: np.random.Generator, n: int, dim: int = 64) -> np.ndarray:
    # a place field: each place's descriptor changes over a few frames along the route
    from scipy.ndimage import gaussian_filter1d

    return gaussian_filter1d(rng.normal(size=(n, dim)), 2.0, axis=0) * 3


def test_default_follows_a_double_speed_run_and_abstains_on_a_detour():
    rng = np.random.default_rng(3)
    place = _route(rng, 400)
    ref = place + rng.normal(size=place.shape)
    detour = _route(np.random.default_rng(99), 60)  # places the reference never saw
    test = np.concatenate([place[0:200:2], detour, place[200:400:2]]) + rng.normal(size=(260, 64))
    a = aligner.align(test, [ref])
    assert a.formulation == "global"
    truth = np.concatenate([np.arange(0, 200, 2), np.full(60, -1), np.arange(200, 400, 2)])
    has = truth >= 0
    ok = a.matched & (np.abs(a.best_frame - truth) <= 2)
    assert ok[has].mean() > 0.95
    # the detour is told from the route by its confidence (an abstention threshold at the
    # default's hidden cost leaves about half of this noise-like detour unmatched: 0.53)
    assert suite.roc_auc(a.no_match_evidence, ~has) > 0.95
    assert (~a.matched[100:160]).mean() > 0.4
    assert a.matched[has].mean() > 0.95


def test_default_is_the_same_in_any_order_of_references_and_run_to_run():
    rng = np.random.default_rng(5)
    place = _route(rng, 200)
    refs = [place + rng.normal(size=place.shape) for _ in range(3)]
    test = place[::2] + rng.normal(size=(100, 64))
    base = aligner.align(test, refs)
    again = aligner.align(test, refs)
    np.testing.assert_array_equal(base.best_frame, again.best_frame)
    np.testing.assert_array_equal(base.score, again.score)
    for order in ((2, 0, 1), (1, 2, 0)):
        other = aligner.align(test, [refs[i] for i in order])
        np.testing.assert_array_equal(np.asarray(order)[other.best_ref], base.best_ref)
        np.testing.assert_array_equal(other.best_frame, base.best_frame)


def test_energy_of_the_returned_path_is_the_optimum():
    rng = np.random.default_rng(8)
    place = _route(rng, 150)
    ref = place + rng.normal(size=place.shape)
    test = place[20:120] + rng.normal(size=(100, 64))
    a = align_global(test, [ref])
    cost = global_costs(test, [ref])
    e = energy_of(cost, [150], a.path_ref, a.path_frame)
    assert e == round(a.info["energy"] * 64)
    truth = energy_of(cost, [150], np.zeros(100, int), np.arange(20, 120))
    assert e <= truth


@pytest.mark.parametrize("kwargs, match", [
    (dict(k_max=3), "k_max does not apply to formulation='global'"),
    (dict(eta=0.1), "eta does not apply"),
    (dict(velocity=2.0), "velocity does not apply"),
    (dict(solver="maxflow"), "does not solve formulation='global'"),
    (dict(couple_references=False), "couple_references"),
])
def test_global_arguments_refused_before_any_work(kwargs, match):
    d = np.random.default_rng(0).random((10, 4))
    with pytest.raises(ValueError, match=match):
        aligner.align(d, [d], **kwargs)


def test_suite_cases_have_exact_truth_and_halves_by_seed(tmp_path):
    cases = suite.build_cases(("gardens",), seeds=(0, 1))
    assert {c.half for c in cases} == {"tuning", "check"}
    assert len({(tuple(c.test_index), tuple(map(tuple, c.ref_index))) for c in cases}) == len(cases)  # no case twice
    for c in cases:
        truth = c.truth()
        for i, idx in enumerate(c.ref_index):
            ok = truth[i] >= 0
            # the true frame shows the nearest source frame, inside the reference's stretch
            gap = np.abs(idx[truth[i][ok]] - c.test_index[ok])
            assert (gap <= 1).all() or c.kind == "multi_ref"
    detour = next(c for c in cases if c.kind == "detour")
    assert not detour.covered().all()


def test_suite_truth_a_reference_covers_half_its_spacing_past_its_ends():
    """A reference at 2x (source frames 0, 2, .., 8) covers source frame 9 (one from its
    last frame, half its spacing) but not 10; a reference at 1x (2..6) neither 1 nor 7."""
    c = suite.Case(name="x", half="check", source="gardens", kind="multi_ref", seed=0, test_run="a", ref_runs=("b", "b"),
                   test_index=np.arange(12), ref_index=(np.arange(0, 10, 2), np.arange(2, 7)))
    t = c.truth()
    assert t[0].tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4, -1, -1]
    assert t[1].tolist() == [-1, -1, 0, 1, 2, 3, 4, -1, -1, -1, -1, -1]
    assert c.covered().tolist() == [True] * 10 + [False] * 2


def test_suite_command_quick_writes_both_halves_and_plugs_in_a_method(tmp_path, monkeypatch, gardens_point):
    (tmp_path / "mymatcher.py").write_text(textwrap.dedent('''
        import numpy as np
        from aligner.matches import Matches
        DESCRIPTOR = "hog"
        def backwards(test, refs):  # every frame matched to the reference driven the other way
            m = len(test)
            f = np.maximum(len(refs[0]) - 1 - np.arange(m), 0)
            return Matches("backwards", np.zeros(m, int), f, np.zeros(m), f[None], np.zeros((1, m)))
    '''))
    monkeypatch.syspath_prepend(str(tmp_path))
    from placeenv.cli import main

    out = tmp_path / "out"
    assert main(["suite", "--quick", "--kinds", "double,detour", "--methods", "default,dag", "--method",
                 "mymatcher:backwards", "--out", str(out), "--data", str(gardens_point.parent)]) == 0
    rows = json.loads((out / "suite.json").read_text())["rows"]
    by = {(r["case"], r["method"]): r for r in rows}
    assert {r["half"] for r in rows} == {"tuning", "check"}
    for (case, method), r in by.items():
        if method == "default":
            # the default at or above the faithful DAG on every case, and far above a wrong matcher
            assert r["accuracy"] >= by[(case, "dag")]["accuracy"], case
            assert r["accuracy"] > by[(case, "mymatcher:backwards")]["accuracy"] + 0.3, case
            assert r["model"]["verdict"] in ("model error", "truth optimal")  # never a search error
            if r["no_match_frames"]:
                assert r["no_match_auc"] > 0.8, case  # measured: 0.835 and up (issue 24 asks 0.95: not met)
    assert (out / "suite.png").stat().st_size > 10_000 and "check half" in (out / "suite.md").read_text()


def test_suite_bad_arguments_exit_2(tmp_path, capsys):
    from placeenv.cli import main

    for args, message in ((["--methods", "magic"], "unknown method 'magic'"), (["--kinds", "warp"], "unknown kind"),
                          (["--seeds", "-1"], "--seeds"), (["--method", "nomodule_xyz:f"], "cannot import")):
        with pytest.raises(SystemExit) as e:
            main(["suite", "--out", str(tmp_path / "o"), *args])
        assert e.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_compare_and_align_give_the_same_default_matches(gardens_point):
    """One default in every command: compare's max-flow row is align's default, bit for bit."""
    from aligner.compare import DEFAULT_CONF, confs, main, select_methods

    test, refs = gardens_point / "day_left", [gardens_point / "day_right", gardens_point / "night_right"]
    conf = select_methods(confs[DEFAULT_CONF], ["maxflow"])
    comparison, _ = main(conf, test, refs, progress=False)
    row = next(r for r in comparison.runs if r.name == "maxflow")
    direct = aligner.align(test, refs)
    assert direct.info["descriptor"] == row.matches.info["descriptor"] == "hog"
    np.testing.assert_array_equal(row.matches.best_ref, direct.best_ref)
    np.testing.assert_array_equal(row.matches.best_frame, direct.best_frame)
    np.testing.assert_array_equal(row.matches.score, direct.score)


def test_a_pick_that_ties_the_first_candidate_leads_and_its_neighbours_give_way():
    from aligner.global_align import CANDIDATES, _ranked_states

    block = np.repeat([0, 1], 100)
    spare = CANDIDATES + 2
    cand = np.array([[10, 40, 12, 60, 8, 70, 80, 90, 150, 160, 170, 180][:spare],
                     [10, 40, 12, 60, 8, 70, 80, 90, 150, 160, 170, 180][:spare]])
    pick = np.array([11, 10])  # a tie: the path's state is not the DP's first candidate / it is
    out = _ranked_states(cand, pick, block)
    # 10 and 12 are within TOLERANCE of 11; 8 is not; the two spares fill the ranks
    assert out[0].tolist() == [11, 40, 60, 8, 70, 80, 90, 150, 160, 170]
    assert out[1].tolist() == cand[1, :CANDIDATES].tolist()
    # a state of the other reference is never suppressed by the pick
    out = _ranked_states(np.array([[99, 101, 100 + 3, 50, 20, 30, 60, 70, 80, 90, 10, 40]]), np.array([100]), block)
    assert out[0].tolist() == [100, 99, 103, 50, 20, 30, 60, 70, 80, 90]


def test_velocity_model_check_scores_the_truth_under_the_previous_default():
    """The 'before' model check: a synchronised pair whose truth the velocity model
    scores finitely, a test that turns back (advances below the prior's bound of 0: an
    infinite truth energy, a model error), and cases it cannot express (two references, an
    uncovered frame) left out."""
    rng = np.random.default_rng(3)
    place = np.cumsum(rng.normal(size=(400, 32)), axis=0)
    desc = (place + 0.3 * rng.normal(size=place.shape)).astype(np.float32)
    sync = suite.Case(name="s", half="check", source="x", kind="sync", seed=0, test_run="a", ref_runs=("b",),
                      test_index=np.arange(120), ref_index=(np.arange(120),))
    got = suite.velocity_model_check(sync, desc[:120], [desc[:120] + 0.05])
    assert np.isfinite(got["energy_truth"]) and got["verdict"] in ("truth optimal", "model error", "search error")
    assert got["energy_found"] <= got["energy_truth"] + 1e-9 or got["verdict"] == "search error"
    back = np.concatenate([np.arange(0, 150), np.arange(149, 60, -1)])
    turn = suite.Case(name="f", half="check", source="x", kind="sync", seed=0, test_run="a", ref_runs=("b",),
                      test_index=back, ref_index=(np.arange(150),))
    got = suite.velocity_model_check(turn, desc[back], [desc[:150]])
    assert got["energy_truth"] == float("inf") and got["verdict"] == "model error"
    two = suite.Case(name="t", half="check", source="x", kind="multi_ref", seed=0, test_run="a", ref_runs=("b", "b"),
                     test_index=np.arange(50), ref_index=(np.arange(50), np.arange(50)))
    assert suite.velocity_model_check(two, desc[:50], [desc[:50], desc[:50]]) == {}
    part = suite.Case(name="p", half="check", source="x", kind="test_longer", seed=0, test_run="a", ref_runs=("b",),
                      test_index=np.arange(80), ref_index=(np.arange(20, 60),))
    assert suite.velocity_model_check(part, desc[:80], [desc[20:60]]) == {}


def test_evidence_split_finds_two_separated_populations_and_not_one():
    """The second look at abstention: two populations far apart (matches at -3 z, frames
    past the reference at -0.5 z) are split between them; one population, even with a
    long tail (stops), is not; too small a side is not a population."""
    from aligner.global_align import evidence_split

    rng = np.random.default_rng(0)
    two = np.concatenate([rng.normal(-3.0, 0.3, 600), rng.normal(-0.5, 0.3, 400)])
    t = evidence_split(two)
    assert t is not None and -2.5 < t < -1.0
    one = np.concatenate([rng.normal(-2.5, 0.5, 950), rng.uniform(-1.5, 0.0, 50)])
    assert evidence_split(one) is None
    few = np.concatenate([rng.normal(-3.0, 0.3, 990), rng.normal(-0.5, 0.1, 10)])
    assert evidence_split(few) is None
    assert evidence_split(np.zeros(3)) is None


def test_default_abstains_on_the_upper_population_but_keeps_the_path(monkeypatch):
    """The split's wiring: the frames of the path at or above the threshold abstain, the
    path and the picks stay what the search found, and matches.csv says which look
    abstained (the threshold here: the run's median evidence)."""
    from aligner import global_align
    from aligner.commands.align import NO_MATCH_REASON, SPLIT_REASON, matches_csv

    rng = np.random.default_rng(5)
    place = np.cumsum(rng.normal(size=(700, 48)), axis=0)
    ref = (place[:300] + 0.2 * rng.normal(size=(300, 48))).astype(np.float32)
    test = (np.concatenate([place[:300], place[400:500]]) + 0.2 * rng.normal(size=(400, 48))).astype(np.float32)
    plain = aligner.align(test, [ref])
    monkeypatch.setattr(global_align, "evidence_split", lambda ev: float(np.median(ev)))
    a = aligner.align(test, [ref])
    thr = float(np.median(a.no_match_evidence))
    on_path = a.path_ref >= 0
    np.testing.assert_array_equal(a.path_frame, plain.path_frame)
    np.testing.assert_array_equal(a.best_frame, plain.best_frame)
    np.testing.assert_array_equal(a.matched, on_path & (a.no_match_evidence < thr))
    assert a.info["abstained_by_split"] == int((on_path & (a.no_match_evidence >= thr)).sum()) > 0
    import csv

    rows = list(csv.DictReader(matches_csv(a, ["ref"]).splitlines()))
    for j, row in enumerate(rows):
        want = "" if a.matched[j] else (SPLIT_REASON if on_path[j] else NO_MATCH_REASON)
        assert (int(row["matched"]), row["reason"]) == (int(a.matched[j]), want)


def test_align_global_takes_costs_made_once():
    """Costs made by global_costs once give the alignment computed from scratch; a matrix
    of the wrong shape is refused before the search."""
    from aligner import global_align

    rng = np.random.default_rng(9)
    place = np.cumsum(rng.normal(size=(200, 24)), axis=0)
    t = (place[20:140] + 0.2 * rng.normal(size=(120, 24))).astype(np.float32)
    r = (place[:160] + 0.2 * rng.normal(size=(160, 24))).astype(np.float32)
    cost = global_align.global_costs(t, [r], 10)
    a = global_align.align_global(t, [r], half_length=10, hidden_cost=-1.5)
    b = global_align.align_global(t, [r], half_length=10, hidden_cost=-1.5, costs=cost)
    for f in ("best_ref", "best_frame", "score", "matched", "no_match_evidence", "path_frame"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    with pytest.raises(global_align.GlobalAlignError, match="costs must be the whole"):
        global_align.align_global(t, [r], costs=cost[:-1])
