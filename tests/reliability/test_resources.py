"""Defect 1: unbounded --k-max and --size. Resources are estimated from the arguments and
checked before any work or output folder; k_max is clamped to what the sequences allow."""
from __future__ import annotations

import json
import time

import numpy as np
import pytest

from aligner import resources
from aligner.align import align
from aligner.network import build_network
from placeenv.cli import main as cli_main

from reliability_helpers import run_cli, write_frames


@pytest.mark.parametrize("command", ["align", "compare"])
@pytest.mark.parametrize("extra, message", [
    (["--k-max", "1000000000"], "beyond any sequence"),
    (["--size", "100000x100000"], "would need about"),
])
def test_huge_k_max_and_size_exit_2_at_once_with_nothing_written(frames, tmp_path, command, extra, message, capsys):
    test, ref = frames
    out = tmp_path / "out"
    # --k-max is the velocity/paper formulations' (the default has none)
    form = ["--formulation", "velocity"] if command == "align" and "--k-max" in extra else []
    args = [command, *form, "--test", str(test), "--ref", str(ref), "--out", str(out), *extra]
    p = run_cli(*args)
    assert p.returncode == 2, p.stderr
    assert message in p.stderr and "Traceback" not in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    assert not out.exists() and not list(tmp_path.glob(".out.*"))
    # the check is arithmetic on the arguments: timed in this process, without Python's start-up
    # and imports (seconds on a loaded machine); measured in milliseconds, bounded loosely
    t0 = time.perf_counter()
    with pytest.raises(SystemExit) as e:
        cli_main(args)
    seconds = time.perf_counter() - t0
    assert e.value.code == 2 and message in capsys.readouterr().err
    assert seconds < 10


def test_k_max_in_scientific_notation_is_refused_by_the_parser(frames, tmp_path):
    test, ref = frames
    p = run_cli("align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "o"), "--k-max", "1e9")
    assert p.returncode == 2 and "--k-max" in p.stderr and not (tmp_path / "o").exists()


def test_memory_limit_names_the_arguments(monkeypatch, frames, tmp_path, capsys):
    test, ref = frames
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "1M")
    with pytest.raises(SystemExit) as e:
        cli_main(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--ref", str(write_frames(tmp_path / "r2", 20)), "--k-max", "19",
                  "--size", "320x240", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "PLACEMATCH_MAX_MEMORY" in err and "40 frames" not in err and "60 frames of 320x240" in err
    assert "--size or --k-max" in err


def test_large_k_max_is_clamped_with_a_note(frames, tmp_path, capsys):
    test, ref = frames
    out = tmp_path / "out"
    assert cli_main(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "100000", "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "--k-max 100000 lowered to 19" in captured.err
    assert json.loads((out / "alignment.json").read_text())["params"]["k_max"] == 19


@pytest.mark.parametrize("formulation", ["paper", "exact"])
@pytest.mark.parametrize("n_refs", [1, 2])
def test_clamping_changes_no_match(formulation, n_refs):
    # levels beyond max(m, m_i) - 1 lie outside every reference: they can hold no match
    rng = np.random.default_rng(3)
    test = rng.integers(0, 255, (15, 30, 40), dtype=np.uint8)
    refs = [rng.integers(0, 255, (12 + 3 * i, 30, 40), dtype=np.uint8) for i in range(n_refs)]
    top = resources.useful_k_max(len(test), [len(r) for r in refs])
    a = align(test, refs, k_max=top, formulation=formulation, eta=0.3)
    b = align(test, refs, k_max=top + 6, formulation=formulation, eta=0.3)
    assert (a.best_frame == b.best_frame).all() and (a.best_ref == b.best_ref).all()
    assert (a.local_frame == b.local_frame).all()
    np.testing.assert_allclose(a.score, b.score)


def test_clamp_rule_and_limit():
    assert resources.clamp_k_max(5, 20, [30]) == (5, None)
    k, note = resources.clamp_k_max(40, 20, [30, 10])
    assert k == 29 and "lowered to 29" in note
    with pytest.raises(resources.ResourceError, match="beyond any sequence"):
        resources.clamp_k_max(resources.MAX_K_MAX + 1, 20, [30])


@pytest.mark.parametrize("formulation", ["paper", "exact"])
@pytest.mark.parametrize("couple", [True, False])
def test_network_size_counts_the_built_network(formulation, couple):
    rng = np.random.default_rng(0)
    N, m, k = 3, 7, 2
    cost = rng.random((N, m, 2 * k + 1))
    net = build_network(cost, eta=0.01, formulation=formulation, couple_references=couple)
    nodes, arcs = resources.network_size(N, m, k, formulation, couple)
    assert nodes == net.num_nodes
    # uncoupled, the edge list still holds the between-reference edges, at capacity 0
    unused = 0 if couple else net.occ_i.size * (2 if formulation == "exact" else 1)
    assert arcs == len(net.edges.tails) - unused + len(net.source_nodes) + len(net.sink_nodes)


def test_estimate_grows_with_the_arguments_and_the_check_uses_memory(monkeypatch):
    small = resources.estimate(20, [20], (320, 240), 5)
    assert resources.check(small) is small
    big = resources.estimate(20, [20], (100000, 100000), 5)
    assert big.frame_bytes == 40 * 100000 * 100000
    with pytest.raises(resources.ResourceError, match="would need about"):
        resources.check(big)
    monkeypatch.setattr(resources, "available_memory", lambda: 2**20)
    with pytest.raises(resources.ResourceError, match="of memory available"):
        resources.check(small)
