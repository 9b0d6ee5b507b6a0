"""The beam search above the whole-matrix limit: exact costs on its bands, the whole search's
optimum where its band holds it, recovery after a detour or a jump, nodes that do not grow
with the run, bad configurations refused before any work."""
from __future__ import annotations

import numpy as np
import pytest

from aligner import beam
from aligner.global_align import D_MAX, HIDDEN_COST, JUMP_COST, align_global, global_costs, line_half_length
from aligner.sequence_costs import SCALE
from scenes import city

KW = dict(d_max=D_MAX, hidden=int(HIDDEN_COST * SCALE), jump=int(JUMP_COST * SCALE), window=2, candidates=12)


def _city(tmp_path, **conf):
    return city.load(city.generate(conf, tmp_path / "city"), mmap=False)


def test_band_costs_are_the_whole_matrix_costs(tmp_path):
    test, refs, _, _ = _city(tmp_path, test_frames=700, references=2, seed=3)
    half = line_half_length(len(test), [len(r) for r in refs])
    whole = global_costs(test, refs, half)
    bc = beam.BandCosts(beam.Run(test, "test"), [beam.Run(r, "ref") for r in refs], half)
    n0 = len(refs[0])
    # inside, at every border of the matrix, and crossing a block of background rows
    for ref, r0, r1, c0, c1 in [(0, 0, 60, 0, 90), (0, 300, 420, 100, 400), (1, 650, 700, 0, len(refs[1])),
                                (1, 200, 300, len(refs[1]) - 30, len(refs[1])), (0, 250, 270, 5, 6)]:
        off = 0 if ref == 0 else n0
        np.testing.assert_array_equal(bc.window(ref, r0, r1, c0, c1), whole[r0:r1, off + c0:off + c1])


def test_one_chunk_whose_band_holds_the_optimum_is_the_optimum(tmp_path):
    test, refs, _, _ = _city(tmp_path, test_frames=600, references=2, seed=4, detour=None)
    exact = align_global(test, refs)
    assert exact.info["search"] == "whole"
    res = align_global(test, refs, max_cells=0, beam_conf={"chunk": 1024, "beams": 8})
    assert res.info["search"] == "beam" and res.cost is None
    # the premise, checked: the band (the chunk's windows) holds the exact optimum path
    search = beam.BeamSearch(test, refs, half=line_half_length(600, [len(r) for r in refs]),
                             conf={"chunk": 1024, "beams": 8}, **KW)
    wins = beam.merge_windows(search.relocalise(0, 600), D_MAX)
    inside = [exact.path_ref[j] < 0 or any(w[0] == exact.path_ref[j] and w[1] <= exact.path_frame[j] < w[2] for w in wins)
              for j in range(600)]
    assert all(inside)
    assert res.info["energy"] == exact.info["energy"]
    np.testing.assert_array_equal(res.path_ref, exact.path_ref)
    np.testing.assert_array_equal(res.path_frame, exact.path_frame)
    np.testing.assert_array_equal(res.matched, exact.matched)


def test_the_energy_is_never_below_the_exact_optimum_and_picks_agree(tmp_path):
    test, refs, tpos, rpos = _city(tmp_path, test_frames=1000, references=2, seed=7)
    exact = align_global(test, refs)
    res = align_global(test, refs, max_cells=0)
    assert res.info["energy"] >= exact.info["energy"]  # a subset of the states
    same = (res.best_ref == exact.best_ref) & (res.best_frame == exact.best_frame)
    assert same.mean() > 0.9
    a = city.accuracy(res.best_ref, res.best_frame, res.matched, tpos, rpos)["accuracy"]
    b = city.accuracy(exact.best_ref, exact.best_frame, exact.matched, tpos, rpos)["accuracy"]
    assert a >= b - 0.02


# both skip further than a band reaches (D_MAX x its rows): only a relocalisation finds the run again
@pytest.mark.parametrize("detour", [{"at": 0.3, "share": 0.05, "skip_m": 5000.0},  # off the route, then further on
                                    {"at": 0.3, "share": 0.0, "skip_m": 5000.0}])  # a jump ahead
def test_recovers_after_a_detour_or_a_jump(tmp_path, detour):
    test, refs, tpos, rpos = _city(tmp_path, test_frames=2000, references=1, seed=11, detour=detour,
                                   coverage=[[0.0, 1.0]])
    # routine relocalisation off: only losing the hypotheses may bring the band back
    res = align_global(test, refs, max_cells=0, beam_conf={"relocalise_every": 10**6})
    after = slice(int(2000 * (detour["at"] + detour["share"])) + 64, 2000)
    acc = city.accuracy(res.best_ref[after], res.best_frame[after], res.matched[after], tpos[after], rpos)
    assert acc["accuracy"] > 0.9
    assert res.info["beam"]["researched"] + res.info["beam"]["relocalisations"] >= 2
    assert res.info["beam"]["relocalisations"] < 8  # lost once, not every chunk


def test_nodes_and_memory_do_not_grow_with_the_run(tmp_path):
    # short lines and chunks, so that a band is small beside the reference at both lengths
    # (a band clipped at the reference's ends would flatter the short run)
    conf = {"chunk": 16, "overlap": 5, "beams": 2}
    counts = {}
    for m in (1000, 4000):
        test, refs, _, _ = _city(tmp_path / str(m), test_frames=m, references=1, seed=1, detour=None,
                                 coverage=[[0.0, 1.0]])
        s = beam.BeamSearch(test, refs, half=5, conf=conf, **KW)
        s.run()
        counts[m] = s.stats
    rows = 16 + 2 * 5
    # a chunk's band: at most 2 x beams windows (continuation + relocalisation), each the
    # reach of D_MAX over its rows plus the margins, whatever m
    bound = rows * 2 * 2 * (D_MAX * rows + 2 * (32 + 8) + 1)
    for st in counts.values():
        assert st["peak_chunk_cells"] <= bound
    for key in ("nodes", "coarse_nodes"):
        per_frame = {m: st[key] / m for m, st in counts.items()}
        assert per_frame[4000] <= 1.15 * per_frame[1000], key


@pytest.mark.parametrize("conf, word", [
    ({"chunk": 30}, "chunk"),
    ({"overlap": 5}, "overlap"),
    ({"beams": 0}, "beams"),
    ({"lost_hidden": 1.5}, "lost_hidden"),
    ({"width": 3}, "unknown"),
])
def test_bad_configurations_refused_before_work(conf, word):
    class Untouchable(np.ndarray):
        def __array_finalize__(self, obj):  # reading it would be work
            pass

    with pytest.raises(beam.BeamError, match=word):
        beam.check_conf(conf, half=20, d_max=D_MAX)
    with pytest.raises(beam.BeamError, match=word):
        align_global(np.ones((500, 4)), [np.ones((500, 4))], max_cells=0, beam_conf=conf)
