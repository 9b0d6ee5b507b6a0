"""`placematch generate` and `placematch show`: outputs, and clear errors before any work."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from placeenv.cli import main as cli
from scenes.show import default_speed_path


@pytest.mark.parametrize("args, message", [
    (["generate", "nordland", "--out", "{out}"], "unknown preset 'nordland'; known presets: nordland-like"),
    (["generate", "demo", "--out", "{out}", "--size", "320by240"], "--size must look like WIDTHxHEIGHT"),
    (["generate", "demo", "--out", "{out}", "--size", "8x8"], "size 8x8 is out of range"),
    (["generate", "demo", "--out", "{out}", "--frames", "-5"], "--frames must be a positive"),
    (["generate", "demo", "--out", "{out}", "--frames", "0"], "--frames must be a positive"),
    (["generate", "demo", "--out", "{out}", "--workers", "0"], "--workers must be >= 1"),
    (["generate", "demo", "--out", "{out}", "--set", '{"world": {"tres": {}}}'], "world.tres"),
    (["generate", "demo", "--out", "{out}", "--set", "[1"], "--set must be a JSON object"),
])
def test_bad_generate_arguments_exit_2_naming_the_input(args, message, tmp_path: Path, capsys) -> None:
    out = tmp_path / "ds"
    with pytest.raises(SystemExit) as e:  # the dispatcher exits 2 on ValueError/OSError
        cli([a.replace("{out}", str(out)) for a in args])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "placematch generate: error:" in err and message in err, err
    assert not out.exists()  # nothing was created, let alone rendered


def test_unwritable_output_folder_is_an_error_before_rendering(tmp_path: Path, capsys) -> None:
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    for out in (blocker, blocker / "ds"):
        with pytest.raises(SystemExit) as e:
            cli(["generate", "demo", "--out", str(out)])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert str(out) in err and ("not writable" in err or "not a folder" in err)


def test_generate_then_show(tmp_path: Path, capsys) -> None:
    out = tmp_path / "ds"
    assert cli(["generate", "demo", "--out", str(out), "--size", "64x48", "--frames", "6", "--seed", "3",
                "--workers", "1", "--no-progress"]) == 0
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["seed"] == 3 and meta["size"] == [64, 48] and meta["config"]["frames"] == 6
    assert all(len(list((out / r / "frames").iterdir())) == 6 for r in meta["runs"])
    sheet = tmp_path / "sheet.png"
    assert cli(["show", str(out), "--out", str(sheet), "--places", "3"]) == 0
    img = cv2.imread(str(sheet))
    speed = cv2.imread(str(default_speed_path(sheet)))
    assert img is not None and speed is not None
    assert img.shape[1] > img.shape[0]  # 3 places wide, 4 runs high at 4:3 thumbnails
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_show_refuses_a_folder_that_is_not_a_finished_dataset(tmp_path: Path, capsys) -> None:
    (tmp_path / "half").mkdir()
    (tmp_path / "half" / "day").mkdir()
    with pytest.raises(SystemExit) as e:
        cli(["show", str(tmp_path / "half"), "--out", str(tmp_path / "s.png")])
    assert e.value.code == 2
    assert "has no dataset.json" in capsys.readouterr().err


def test_show_any_folder_of_frames(tmp_path: Path, capsys) -> None:
    rng = np.random.default_rng(0)
    for run, n in (("query", 7), ("ref", 12)):
        (tmp_path / "vpr" / run).mkdir(parents=True)
        for k in range(n):
            cv2.imwrite(str(tmp_path / "vpr" / run / f"{k}.jpg"), rng.integers(0, 255, (24, 40, 3), dtype=np.uint8))
    sheet = tmp_path / "sheet.png"
    assert cli(["show", str(tmp_path / "vpr"), "--out", str(sheet), "--places", "4"]) == 0
    printed = capsys.readouterr().out
    assert "no poses: no speed plot" in printed and "generate" not in printed
    img = cv2.imread(str(sheet))
    assert img is not None and img.shape[1] > img.shape[0]  # 4 columns, 2 rows
    assert not default_speed_path(sheet).exists()
    # a single folder of images is one run
    sheet1 = tmp_path / "one.png"
    assert cli(["show", str(tmp_path / "vpr" / "ref"), "--out", str(sheet1)]) == 0
    assert cv2.imread(str(sheet1)) is not None
    # an empty folder is an error that does not talk about resuming a generation
    (tmp_path / "empty" / "day").mkdir(parents=True)
    with pytest.raises(SystemExit):
        cli(["show", str(tmp_path / "empty"), "--out", str(tmp_path / "e.png")])
    err = capsys.readouterr().err
    assert "has no dataset.json" in err and "generate" not in err
