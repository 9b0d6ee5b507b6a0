"""Issue 25, item 2: a command deletes or replaces only what its manifest proves it wrote,
refuses a folder it did not write (unless --force), never removes a folder it did not make,
and refuses --out "", --out / and an --out equal to or inside an input."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

import scenes.generate as gen
from placematch_io import MANIFEST, OutputSet, check_output_folder, write_text_atomic
from placeenv.cli import main as cli
from scenes.dataset import RunWriter, partial_runs
from scenes.presets import get_preset

from reliability_helpers import write_frames

KNOWN = ("matches.csv", "surface.png", "pr.png", "alignment.json", "experience.graphml")


def _align(test: Path, ref: Path, out: str, *extra: str) -> int:
    return cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "3", "--out", out, *extra])


def _refused(capsys, fn, *args) -> str:
    with pytest.raises(SystemExit) as e:
        fn(*args)
    assert e.value.code == 2
    return capsys.readouterr().err


def test_the_users_files_of_output_names_are_never_replaced(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 8), write_frames(tmp_path / "r", 8)
    out = tmp_path / "results"
    out.mkdir()
    mine = {"pr.png": b"my figure", "surface.png": b"my surface", "experience.graphml": b"<my graph/>"}
    for name, data in mine.items():
        (out / name).write_bytes(data)
    for extra in ((), ("--no-plot",)):
        err = _refused(capsys, _align, test, ref, str(out), *extra)
        assert f"--out {out} is a non-empty folder that placematch did not write" in err and "--force" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == mine


def test_a_users_folder_named_like_an_output_is_never_removed(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 8), write_frames(tmp_path / "r", 8)
    out = tmp_path / "results"
    (out / "surface.png").mkdir(parents=True)
    (out / "surface.png" / "thesis.tex").write_text("years of work")
    err = _refused(capsys, _align, test, ref, str(out), "--force")  # not even with --force
    assert f"{out / 'surface.png'} is a folder placematch did not make" in err
    assert (out / "surface.png" / "thesis.tex").read_text() == "years of work"
    # and at the level of the writer, with a manifest that lists the name (forged or stale)
    write_text_atomic(out / MANIFEST, json.dumps({"files": {"surface.png": {"size": 0, "sha256": ""}}}))
    with pytest.raises(IsADirectoryError, match="is a folder placematch did not make"):
        with OutputSet(out, KNOWN, "--out", force=True) as tmp:
            write_text_atomic(tmp / "surface.png", "x")
    assert (out / "surface.png" / "thesis.tex").read_text() == "years of work"


def test_a_set_replaces_only_files_its_manifest_proves_and_keeps_changed_ones(tmp_path):
    out = tmp_path / "set"
    with OutputSet(out, KNOWN) as tmp:
        write_text_atomic(tmp / "matches.csv", "one")
        write_text_atomic(tmp / "pr.png", "png one")
    manifest = json.loads((out / MANIFEST).read_text())["files"]
    assert sorted(manifest) == ["matches.csv", "pr.png"]
    (out / "pr.png").write_text("edited by the user")  # no longer what the command wrote
    with pytest.raises(FileExistsError, match="pr.png was not written by placematch"):
        OutputSet(out, KNOWN).__enter__()
    (out / "notes.txt").write_text("mine")
    with OutputSet(out, KNOWN, force=True) as tmp:  # --force: the named output is replaced ...
        write_text_atomic(tmp / "matches.csv", "two")
    assert (out / "matches.csv").read_text() == "two"
    assert (out / "pr.png").read_text() == "edited by the user"  # ... a changed file not in this set stays
    assert (out / "notes.txt").read_text() == "mine"
    # a forged manifest naming a path outside the folder proves nothing
    (tmp_path / "victim.txt").write_text("keep")
    write_text_atomic(out / MANIFEST, json.dumps({"files": {"../victim.txt": {"size": 4, "sha256": "x"}}}))
    with OutputSet(out, KNOWN, force=True) as tmp:
        write_text_atomic(tmp / "matches.csv", "three")
    assert (tmp_path / "victim.txt").read_text() == "keep"


def test_out_empty_root_and_inside_an_input_are_refused(tmp_path, capsys, monkeypatch):
    test, ref = write_frames(tmp_path / "t", 8), write_frames(tmp_path / "r", 8)
    monkeypatch.chdir(tmp_path)
    err = _refused(capsys, _align, test, ref, "")
    assert "--out" in err and "empty path" in err
    err = _refused(capsys, _align, test, ref, "/")
    assert "--out / is the root of the file system" in err
    before = sorted(p.name for p in test.iterdir())
    err = _refused(capsys, _align, test, ref, str(test))
    assert f"--out {test} is the same folder as --test {test}" in err
    err = _refused(capsys, _align, test, ref, str(ref / "sub"))
    assert f"--out {ref / 'sub'} is inside --ref {ref}" in err
    assert sorted(p.name for p in test.iterdir()) == before and not (ref / "sub").exists()
    err = _refused(capsys, cli, ["compare", "--test", str(test), "--ref", str(ref), "--out", str(test), "--quiet"])
    assert f"is the same folder as --test {test}" in err
    with pytest.raises(ValueError, match="inside --dataset"):
        check_output_folder(tmp_path / "t" / "x", "--out", KNOWN, inputs=[("--dataset", tmp_path / "t")])


def test_generate_keeps_the_users_partial_looking_folders(tmp_path, capsys):
    out = tmp_path / "ds"
    conf = get_preset("demo", {"size": [32, 24], "frames": 2})
    out.mkdir()
    (out / "photos").mkdir()
    err = _refused(capsys, cli, ["generate", "demo", "--out", str(out), "--frames", "2", "--size", "32x24",
                                 "--no-progress", "--workers", "1"])
    assert "non-empty folder that no generate wrote (photos)" in err and "--force" in err
    # the user's folders named like a generation's temporaries, in a folder a generation wrote
    gen.main(conf, out, workers=1, progress=False, force=True)
    users = [out / ".x.partial", out / ".x.new-1", out / f".{conf['test']}.partial-old"]
    for u in users:
        u.mkdir()
        (u / "keep.txt").write_text("mine")
    assert not [p for p in partial_runs(out) if p in users]
    conf2 = get_preset("demo", {"size": [32, 24], "frames": 3})  # another config: every run is "old"
    with pytest.raises(gen.GenerateError):  # the runs on disk differ: refused, and nothing deleted
        gen.main(conf2, tmp_path / "ds", workers=1, progress=False)
    gen.main(conf, out, workers=1, progress=False)  # a resume (all done): leftovers are looked at
    assert all((u / "keep.txt").read_text() == "mine" for u in users)
    # a RunWriter meeting a folder of its partial name that it did not make refuses to delete it
    theirs = out / ".newrun.partial"
    theirs.mkdir()
    (theirs / "keep.txt").write_text("mine")
    with pytest.raises(ValueError, match="not a partial run placematch made"):
        RunWriter(out, "newrun", {"a": 1}).__enter__()
    assert (theirs / "keep.txt").read_text() == "mine"


def test_localise_refuses_a_folder_it_did_not_write_and_an_out_inside_the_map(tmp_path, capsys):
    runs = tmp_path / "map"
    write_frames(runs / "day", 8)
    write_frames(runs / "night", 8)
    test = write_frames(tmp_path / "walk", 8)
    out = tmp_path / "loc"
    out.mkdir()
    (out / "summary.csv").write_text("my own summary")
    err = _refused(capsys, cli, ["localise", "--map", str(runs), "--test", str(test), "--out", str(out),
                                 "--workers", "1"])
    assert "non-empty folder that placematch did not write" in err
    assert (out / "summary.csv").read_text() == "my own summary"
    err = _refused(capsys, cli, ["localise", "--map", str(runs), "--test", str(test), "--out",
                                 str(runs / "results"), "--workers", "1"])
    assert f"is inside --map {runs}" in err and not (runs / "results").exists()


def test_localise_runs_again_over_its_own_output(tmp_path, capsys):
    runs = tmp_path / "map"
    write_frames(runs / "day", 8)
    write_frames(runs / "night", 8)
    test = write_frames(tmp_path / "walk", 8)
    out = tmp_path / "loc"
    argv = ["localise", "--map", str(runs), "--test", str(test), "--out", str(out), "--workers", "1",
            "--formulation", "velocity", "--k-max", "2"]
    assert cli(argv) == 0
    first = (out / "walk" / "matches.csv").read_bytes()
    manifest = json.loads((out / MANIFEST).read_text())["files"]
    assert set(manifest) == {"summary.csv", "summary.md", "walk"} and (out / "walk" / MANIFEST).is_file()
    assert cli(argv) == 0  # its own folder: no --force needed
    assert (out / "walk" / "matches.csv").read_bytes() == first and (out / "summary.csv").is_file()


def test_demo_refuses_a_folder_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "placematch-demo"
    out.mkdir()
    (out / "pr.png").write_bytes(b"my figure")
    err = _refused(capsys, cli, ["demo", "--out", str(out), "--quiet"])
    assert "non-empty folder that placematch did not write" in err and "--force" in err
    assert (out / "pr.png").read_bytes() == b"my figure"


def test_run_agent_refuses_a_folder_it_did_not_write(tmp_path, capsys):
    out = tmp_path / "agents"
    out.mkdir()
    (out / "nearest.csv").write_text("my log")
    err = _refused(capsys, cli, ["run-agent", "nearest", "--out", str(out)])
    assert "non-empty folder that placematch did not write" in err
    assert (out / "nearest.csv").read_text() == "my log"


def test_a_full_disk_during_generate_keeps_the_whole_frames_for_the_resume(tmp_path, monkeypatch):
    import errno

    import placematch_io

    conf = get_preset("demo", {"size": [32, 24], "frames": 6})
    out = tmp_path / "ds"
    real_open, written = open, []

    def filling(path, mode="r", *a, **k):
        if "w" in mode and str(path).endswith(".png"):
            if len(written) >= 4:  # the disk fills after four frames
                raise OSError(errno.ENOSPC, "No space left on device", str(path))
            written.append(path)
        return real_open(path, mode, *a, **k)

    monkeypatch.setattr(placematch_io, "open", filling, raising=False)
    with pytest.raises(placematch_io.NoSpaceError, match="no space left on the device of"):
        gen.main(conf, out, workers=1, progress=False)
    kept = sorted(p for p in out.glob(".*.partial/frames/*.png") if not p.name.startswith("."))
    assert len(kept) == 4  # as after a signal: not deleted, so the resume starts from them
    assert not list(out.glob(".*.partial/frames/.*"))  # no half-written temporary
    monkeypatch.setattr(placematch_io, "open", real_open, raising=False)
    rendered = []
    real_block = gen.render_block
    monkeypatch.setattr(gen, "render_block", lambda t: rendered.append(len(t["view"])) or real_block(t))
    gen.main(conf, out, workers=1, progress=False)  # space freed: the same command resumes
    assert (out / "dataset.json").is_file()
    assert sum(rendered) == 4 * 6 - 4  # only the missing frames of the four runs
