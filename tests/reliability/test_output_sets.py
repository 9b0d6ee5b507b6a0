"""Defect 3: output sets are atomic. A set is written beside --out and renamed in whole,
after every argument check; a failed command leaves the previous set as it was; the
temporaries of a killed run are removed by the next run."""
from __future__ import annotations

import errno
import os
import subprocess
import time
from pathlib import Path

import pytest

import aligner.experience_graph as experience_graph
from aligner.sequences import SequenceWarning
from placeenv.cli import main as cli_main
from placematch_io import MANIFEST, OutputSet, write_text_atomic

from reliability_helpers import run_cli


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _align(test: Path, ref: Path, out: Path, *extra: str) -> int:
    return cli_main(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "3", "--out", str(out), *extra])


def test_a_failed_align_leaves_the_previous_set_intact(frames, tmp_path, monkeypatch, capsys):
    test, ref = frames
    out = tmp_path / "out"
    assert _align(test, ref, out) == 0
    before = _files(out)
    assert set(before) == {"matches.csv", "surface.png", "alignment.json", MANIFEST}

    def full_disk(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(experience_graph, "write_graphml", full_disk)  # the last file of the set fails
    with pytest.raises(SystemExit) as e:
        _align(test, ref, out, "--k-max", "2", "--graph")
    assert e.value.code == 2
    assert "no space left" in capsys.readouterr().err
    assert _files(out) == before  # not a new matches.csv beside the old alignment.json
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "ref", "test"]  # no temporaries


def test_a_new_set_replaces_the_old_one_whole(frames, tmp_path):
    test, ref = frames
    out = tmp_path / "out"
    assert _align(test, ref, out, "--graph") == 0
    assert (out / "experience.graphml").is_file()
    assert _align(test, ref, out) == 0
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "alignment.json", "matches.csv", "surface.png"]


def test_other_files_in_the_output_folder_are_kept(frames, tmp_path):
    test, ref = frames
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert _align(test, ref, out, "--graph", "--force") == 0  # a folder placematch did not write: --force
    assert _align(test, ref, out) == 0  # now it holds a manifest
    assert (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "alignment.json", "matches.csv", "notes.txt", "surface.png"]


def test_duplicate_run_names_with_graph_fail_before_anything_is_written(frames, tmp_path, capsys):
    test, ref = frames
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e, pytest.warns(SequenceWarning, match="used twice"):
        cli_main(["align", "--test", str(test), "--ref", str(ref), "--ref", str(ref), "--graph", "--out", str(out)])
    assert e.value.code == 2 and "distinct" in capsys.readouterr().err
    assert not out.exists()


def test_compare_out_is_a_file_fails_before_work(frames, tmp_path):
    test, ref = frames
    blocker = tmp_path / "table"
    blocker.write_text("x")
    t0 = time.perf_counter()
    p = run_cli("compare", "--test", str(test), "--ref", str(ref), "--out", str(blocker), "--quiet")
    assert p.returncode == 2 and "exists and is not a folder" in p.stderr and "Errno" not in p.stderr
    assert time.perf_counter() - t0 < 10  # refused before the methods run, not after them
    assert blocker.read_text() == "x"


def test_compare_writes_its_set_whole(frames, tmp_path):
    test, ref = frames
    out = tmp_path / "cmp"
    p = run_cli("compare", "--test", str(test), "--ref", str(ref), "--out", str(out), "--quiet",
                "--methods", "maxflow,nearest")
    assert p.returncode == 0, p.stderr
    assert sorted(q.name for q in out.iterdir()) == [MANIFEST, "pr.png", "table.json", "table.md"]
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")]


def test_temporaries_of_a_killed_run_are_removed_by_the_next(frames, tmp_path):
    test, ref = frames
    out = tmp_path / "out"
    proc = subprocess.Popen(["true"])  # a pid that has surely exited
    proc.wait()
    stale = tmp_path / f".out.tmp-{proc.pid}-abc123"
    stale.mkdir()
    (stale / "matches.csv").write_text("half")
    live = tmp_path / f".out.tmp-{os.getpid()}-live01"  # a running writer's folder is left alone
    live.mkdir()
    assert _align(test, ref, out) == 0
    assert not stale.exists() and live.exists()


def test_output_set_on_error_changes_nothing(tmp_path):
    out = tmp_path / "set"
    with OutputSet(out, ["a.txt"]) as tmp:
        write_text_atomic(tmp / "a.txt", "one")
    with pytest.raises(RuntimeError):
        with OutputSet(out, ["a.txt"]) as tmp:
            write_text_atomic(tmp / "a.txt", "two")
            raise RuntimeError("fails after writing")
    assert (out / "a.txt").read_text() == "one"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["set"]
