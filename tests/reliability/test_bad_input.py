"""Defects 6 and 7: no silent bad input (truncated or unreadable frames named, mixed sizes
and repeated folders warned, Ctrl-C as one line) and the cache honouring XDG_CACHE_HOME."""
from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

import aligner.commands.align as align_cmd
from aligner.sequences import SequenceError, SequenceWarning, check_images, load_sequence, read_image
from placeenv.cli import main as cli_main
from placeenv.scenario import cache_root

from reliability_helpers import run_cli, write_frames


def _truncate(path: Path, keep: float = 0.6) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])
    return path


@pytest.fixture
def jpeg_frames(tmp_path) -> tuple[Path, Path]:
    return (write_frames(tmp_path / "test", 20, seed=1, ext=".jpg"),
            write_frames(tmp_path / "ref", 20, seed=1, ext=".jpg"))


def test_opencv_alone_accepts_a_truncated_jpeg(jpeg_frames):
    # the reason for the check: the decoder returns an image with its missing part grey
    bad = _truncate(jpeg_frames[0] / "000007.jpg")
    assert cv2.imread(str(bad), cv2.IMREAD_GRAYSCALE) is not None
    with pytest.raises(SequenceError, match=r"000007\.jpg cannot be read as an image: it is truncated .*end-of-image"):
        read_image(bad)


def test_a_truncated_jpeg_is_refused_naming_the_file(jpeg_frames, tmp_path):
    test, ref = jpeg_frames
    _truncate(test / "000007.jpg")
    out = tmp_path / "out"
    p = run_cli("align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "3", "--out", str(out))
    assert p.returncode == 2 and "--test: image file" in p.stderr and "000007.jpg cannot be read as an image: it is truncated" in p.stderr
    assert not out.exists()
    with pytest.raises(SequenceError, match="000007.jpg cannot be read as an image: it is truncated"):
        load_sequence(test)


def test_a_truncated_png_is_refused(frames):
    test, _ = frames
    _truncate(test / "000003.png", 0.9)
    with pytest.raises(SequenceError, match=r"000003\.png cannot be read as an image: it is truncated .*IEND"):
        check_images(test)
    with pytest.raises(SequenceError, match="000003.png cannot be read as an image: it is truncated"):
        load_sequence(test)


def test_compare_names_an_unreadable_jpg_rather_than_miscounting(jpeg_frames, tmp_path):
    test, ref = jpeg_frames
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "frame.jpg").write_bytes(b"this is not a picture")
    p = run_cli("compare", "--test", str(lone), "--ref", str(ref), "--out", str(tmp_path / "o"), "--quiet")
    assert p.returncode == 2 and "frame.jpg cannot be read as an image: it is not a JPEG file" in p.stderr and "frames but" not in p.stderr
    _truncate(test / "000011.jpg")
    p = run_cli("compare", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "o"), "--quiet")
    assert p.returncode == 2 and "000011.jpg cannot be read as an image: it is truncated" in p.stderr
    assert not (tmp_path / "o").exists()


def test_an_empty_file_is_named(frames):
    test, _ = frames
    (test / "000004.png").write_bytes(b"")
    with pytest.raises(SequenceError, match=r"000004\.png cannot be read as an image: it is empty"):
        check_images(test)


def test_mixed_frame_sizes_are_an_explicit_warning(tmp_path):
    folder = write_frames(tmp_path / "mixed", 5, size=(40, 30))
    cv2.imwrite(str(folder / "000002.png"), np.zeros((60, 40), np.uint8))
    with pytest.warns(SequenceWarning, match=r"mixed sizes .*000002\.png is 40x60.*resized to 40x30"):
        seq = load_sequence(folder)
    assert seq.size == (40, 30)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_sequence(write_frames(tmp_path / "even", 5))  # one size: no warning


def test_test_folder_given_as_reference_is_warned(frames, tmp_path):
    test, ref = frames
    p = run_cli("align", "--formulation", "velocity", "--test", str(test), "--ref", str(test), "--k-max", "2", "--out", str(tmp_path / "o"))
    assert p.returncode == 0, p.stderr
    warning = [line for line in p.stderr.splitlines() if "warning" in line]
    assert len(warning) == 1 and warning[0].startswith("placematch align: warning: --ref")
    assert "same folder as --test" in warning[0] and "match itself" in warning[0]
    p = run_cli("align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "2", "--out", str(tmp_path / "p"))
    assert p.returncode == 0 and "warning" not in p.stderr


def test_ctrl_c_is_one_line_and_exit_130(frames, tmp_path, monkeypatch, capsys):
    test, ref = frames

    def interrupted(args):
        raise KeyboardInterrupt

    monkeypatch.setattr(align_cmd, "run", interrupted)
    rc = cli_main(["align", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 130 and err == "placematch align: interrupted\n"


def test_cache_root_order(monkeypatch, tmp_path):
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "pm"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "pm"
    monkeypatch.delenv("PLACEMATCH_CACHE")
    assert cache_root() == tmp_path / "xdg" / "placematch"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/cache")  # invalid per the XDG spec: ignored
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_root() == tmp_path / "home" / ".cache" / "placematch"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert cache_root() == tmp_path / "home" / ".cache" / "placematch"
