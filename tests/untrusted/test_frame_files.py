"""Issue 25, items 3 and 4: frame files are checked from their metadata and headers before
they are read whole or decoded: the pixel bound, decoding in the memory estimate, files on
disk too large for a frame, FIFOs, devices, link loops and non-UTF-8 names, each named."""
from __future__ import annotations

import os
import struct
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

from aligner import resources
from aligner.sequences import MAX_PIXELS, SequenceError, check_images, list_images, load_sequence, read_image
from placeenv.cli import main as cli

from reliability_helpers import write_frames


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def bomb_png(path: Path, w: int, h: int) -> Path:
    """A PNG whose header claims ``w x h`` grey pixels, with one row of data (a few hundred bytes)."""
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + _chunk(b"IHDR", ihdr) + _chunk(b"IDAT", zlib.compress(b"\0" * 64))
                     + _chunk(b"IEND", b""))
    return path


def _align(test: Path, ref: Path, out: Path) -> list[str]:
    return ["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "2", "--out", str(out)]


def _exit2(capsys, argv) -> str:
    with pytest.raises(SystemExit) as e:
        cli(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


def test_a_header_claiming_100000x100000_is_refused_naming_the_file(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    bomb = bomb_png(test / "000003.png", 100_000, 100_000)
    with pytest.raises(SequenceError, match=rf"{bomb} is 100000x100000 .* more than the 50 Mpixel"):
        read_image(bomb)
    err = _exit2(capsys, _align(test, ref, tmp_path / "out"))
    assert str(bomb) in err and "PLACEMATCH_MAX_PIXELS" in err
    # with the bound raised past OpenCV's own limit: OpenCV's refusal, named, not a cv2.error traceback
    os.environ["PLACEMATCH_MAX_PIXELS"] = "1e11"
    try:
        with pytest.raises(SequenceError, match=rf"{bomb} cannot be read as an image"):
            read_image(bomb)
    finally:
        del os.environ["PLACEMATCH_MAX_PIXELS"]


def test_the_pixel_bound_is_documented_and_overridable(tmp_path, monkeypatch):
    assert MAX_PIXELS == 50_000_000
    f = bomb_png(tmp_path / "a.png", 8000, 8000)  # 64 Mpixel
    with pytest.raises(SequenceError, match="more than the 50 Mpixel"):
        check_images(tmp_path)
    monkeypatch.setenv("PLACEMATCH_MAX_PIXELS", "70M")
    check_images(tmp_path)  # allowed now (its bytes are whole; decoding is another matter)
    monkeypatch.setenv("PLACEMATCH_MAX_PIXELS", "lots")
    with pytest.raises(SequenceError, match="PLACEMATCH_MAX_PIXELS='lots' is not a number of pixels"):
        read_image(f)


def test_bomb_pngs_under_max_memory_are_refused_by_the_estimate(tmp_path, capsys, monkeypatch):
    # ten 30000x30000 PNGs, a few hundred bytes each: the working size is small, decoding is not
    test, ref = tmp_path / "t", tmp_path / "r"
    for folder in (test, ref):
        folder.mkdir()
        for k in range(10):
            bomb_png(folder / f"{k:03d}.png", 30_000, 30_000)
    monkeypatch.setenv("PLACEMATCH_MAX_PIXELS", "1e9")  # past the frame bound: the memory check must hold
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "100M")
    err = _exit2(capsys, _align(test, ref, tmp_path / "out") + ["--size", "64x48"])
    assert "of memory" in err and "limit is" in err and "PLACEMATCH_MAX_MEMORY" in err
    est = resources.estimate(10, [10], (64, 48), 2, native=(30_000, 30_000), threads=2)
    assert est.frame_bytes >= 2 * 30_000 * 30_000  # decoding counted, not 20 frames of 64x48


def test_a_2gb_sparse_jpeg_is_refused_from_its_size(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 6, ext=".jpg"), write_frames(tmp_path / "r", 6, ext=".jpg")
    big = test / "000002.jpg"
    with open(big, "r+b") as f:
        f.truncate(2 * 10**9)  # sparse: no disk used, 2 GB to read
    t0 = time.perf_counter()
    with pytest.raises(SequenceError, match=rf"{big} is 2.0 GB on disk, more than a frame .* refused before reading"):
        check_images(test)
    assert time.perf_counter() - t0 < 0.5  # not read (reading 2 GB takes seconds)
    assert str(big) in _exit2(capsys, _align(test, ref, tmp_path / "out"))


@pytest.mark.parametrize("kind", ["fifo", "dev_zero", "loop", "folder"])
def test_odd_files_named_like_frames_are_refused_not_skipped(tmp_path, capsys, kind):
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    odd = test / "000009.png"
    if kind == "fifo":
        os.mkfifo(odd)
        why = "is a FIFO, not a regular file"
    elif kind == "dev_zero":
        odd.symlink_to("/dev/zero")
        why = "is a character device, not a regular file"
    elif kind == "loop":
        odd.symlink_to(odd)
        why = "it is a symbolic link loop"
    else:
        odd.mkdir()
        why = "is a folder, not a regular file"
    t0 = time.perf_counter()
    with pytest.raises(SequenceError, match=why):
        list_images(test)
    with pytest.raises(SequenceError, match=why):
        load_sequence(test)
    err = _exit2(capsys, _align(test, ref, tmp_path / "out"))
    assert "000009.png" in err and why in err
    assert time.perf_counter() - t0 < 20  # a FIFO never blocks the read


def test_a_non_utf8_file_name_is_refused_up_front(tmp_path, capsys):
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    raw = os.fsdecode(b"caf\xe9.png")  # Latin-1 on a UTF-8 system: a surrogate in Python
    try:
        (test / "000001.png").rename(test / raw)
    except (OSError, UnicodeEncodeError):
        pytest.skip("this file system refuses non-UTF-8 names")
    with pytest.raises(SequenceError, match=r"b'caf\\xe9.png' is not valid UTF-8"):
        list_images(test)
    err = _exit2(capsys, _align(test, ref, tmp_path / "out"))
    assert "is not valid UTF-8" in err and "surrogates" not in err
    assert not (tmp_path / "out").exists()


def test_an_unreadable_folder_is_named(tmp_path, capsys):
    if os.geteuid() == 0:
        pytest.skip("root reads a chmod-000 folder")
    test, ref = write_frames(tmp_path / "t", 6), write_frames(tmp_path / "r", 6)
    test.chmod(0)
    try:
        err = _exit2(capsys, _align(test, ref, tmp_path / "out"))
    finally:
        test.chmod(0o755)
    assert f"sequence folder {test} cannot be listed: Permission denied" in err and "Errno" not in err


def test_small_real_frames_still_load(tmp_path):
    folder = write_frames(tmp_path / "ok", 5, ext=".jpg")
    seq = load_sequence(folder)
    assert seq.images.shape == (5, 30, 40) and np.isfinite(seq.images).all()


def test_a_truncated_jpeg_with_an_end_marker_appended_is_refused_up_front(tmp_path, capsys):
    """Its markers are whole (SOI ... EOI), so only decoding the scan can tell; OpenCV and
    Pillow decode it without a word (the missing part grey)."""
    import cv2

    test = tmp_path / "t"
    test.mkdir()
    rng = np.random.default_rng(0)
    for k in range(4):
        ok, buf = cv2.imencode(".jpg", (rng.random((48, 64, 3)) * 255).astype(np.uint8))
        (test / f"{k:06d}.jpg").write_bytes(buf.tobytes())
    whole = (test / "000002.jpg").read_bytes()
    bad = test / "000002.jpg"
    bad.write_bytes(whole[: len(whole) // 2] + b"\xff\xd9")
    assert cv2.imdecode(np.frombuffer(bad.read_bytes(), np.uint8), cv2.IMREAD_COLOR) is not None  # OpenCV takes it
    with pytest.raises(SequenceError, match=r"000002\.jpg.*damaged JPEG data"):
        check_images(test)
    ref = write_frames(tmp_path / "r", 4)
    err = _exit2(capsys, ["align", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "o")])
    assert "000002.jpg" in err and "damaged JPEG" in err and not (tmp_path / "o").exists()
    bad.write_bytes(whole)  # the whole file passes
    assert len(check_images(test)) == 4
