"""Issue 25, items 7 and 11: bounded `show --places`, and messages that name the argument
(link loops, --seed -1, --eta 1e308, a bad .webp under --test, the disk check's units,
run-agent --size beside --dataset)."""
from __future__ import annotations

import time

import pytest

import scenes.generate as gen
from placeenv.cli import main as cli

from reliability_helpers import write_frames


def _exit2(capsys, argv: list[str]) -> str:
    with pytest.raises(SystemExit) as e:
        cli(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "Errno" not in err
    return err


def test_show_places_is_bounded_before_any_work(tmp_path, capsys):
    folder = write_frames(tmp_path / "frames", 10)
    t0 = time.perf_counter()
    err = _exit2(capsys, ["show", str(folder), "--out", str(tmp_path / "sheet.png"), "--places", "2000"])
    assert "--places must be a number of places from 1 to 50, got 2000" in err
    assert time.perf_counter() - t0 < 5 and not (tmp_path / "sheet.png").exists()
    assert cli(["show", str(folder), "--out", str(tmp_path / "sheet.png"), "--places", "50"]) == 0


def test_a_symlink_loop_is_named_as_one(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    loop = tmp_path / "loop"
    loop.symlink_to(loop)
    err = _exit2(capsys, ["align", "--test", str(loop), "--ref", str(ref), "--out", str(tmp_path / "o")])
    assert f"--test: sequence folder {loop} is a symbolic link loop" in err
    err = _exit2(capsys, ["align", "--test", str(test), "--ref", str(ref), "--out", str(loop)])
    assert f"--out {loop} is a symbolic link loop" in err
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "nowhere")
    err = _exit2(capsys, ["compare", "--test", str(test), "--ref", str(ref), "--out", str(dangling), "--quiet"])
    assert f"--out {dangling} is a symbolic link to a missing place" in err
    assert dangling.is_symlink() and not (tmp_path / "nowhere").exists()  # the link is not replaced


def test_compare_seed_minus_one_names_the_flag(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    err = _exit2(capsys, ["compare", "--test", str(test), "--ref", str(ref), "--seed", "-1", "--out",
                          str(tmp_path / "o"), "--quiet"])
    assert "--seed must be a non-negative integer" in err and "got -1" in err


@pytest.mark.parametrize("formulation", ["velocity", "paper"])
def test_eta_1e308_is_refused_naming_eta(tmp_path, capsys, formulation):
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    err = _exit2(capsys, ["align", "--test", str(test), "--ref", str(ref), "--eta", "1e308", "--formulation",
                          formulation, "--out", str(tmp_path / "o")])
    assert "--eta 1e308 is too large" in err and "eta = inf" not in err
    assert not (tmp_path / "o").exists()


def test_a_bad_webp_is_labelled_with_the_flag_and_refused_up_front(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    (test / "000009.webp").write_bytes(b"garbage, not RIFF")
    err = _exit2(capsys, ["align", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "o")])
    assert f"--test: image file {test / '000009.webp'} cannot be read as an image: it is not a WebP file" in err
    assert "test: image" not in err.replace("--test: image", "")


def test_the_disk_check_prints_units_that_show_the_numbers():
    assert gen.human_bytes(3_000_000) == "3.0 MB" and gen.human_bytes(10_000_000) == "10.0 MB"
    assert gen.human_bytes(2.5e9) == "2.5 GB" and gen.human_bytes(512) == "512 bytes"


def test_the_disk_check_message_with_3_mb_free(tmp_path, monkeypatch):
    import shutil

    monkeypatch.setattr(shutil, "disk_usage", lambda p: shutil._ntuple_diskusage(10**9, 10**9 - 3_000_000, 3_000_000))
    plans = [gen.RunPlan.__new__(gen.RunPlan)]
    plans[0].poses = [0] * 100
    with pytest.raises(gen.GenerateError, match=r"need about \d+\.\d MB, 3\.0 MB are free"):
        gen.check_disk_space(tmp_path, plans, [320, 240])


def test_run_agent_size_beside_dataset_is_refused(tmp_path, capsys):
    (tmp_path / "ds").mkdir()
    err = _exit2(capsys, ["run-agent", "nearest", "--dataset", str(tmp_path / "ds"), "--size", "64x48"])
    assert "--size goes with a generated --scenario" in err


def test_an_unlistable_folder_is_named_even_as_root(tmp_path, capsys, monkeypatch):
    # chmod 000 does not stop root; the same error from the listing, as a user meets it
    import os

    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    real = os.scandir

    def scandir(path="."):
        if os.fspath(path) == str(test):
            raise PermissionError(13, "Permission denied", str(path))
        return real(path)

    monkeypatch.setattr(os, "scandir", scandir)
    err = _exit2(capsys, ["align", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "o")])
    assert f"--test: sequence folder {test} cannot be listed: Permission denied" in err
