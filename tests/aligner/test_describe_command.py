"""``placematch describe``: a run's descriptors once, into the cache align reads (issue 27)."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest

import aligner.sequences as sequences
from aligner.features import FeatureCache
from placeenv.cli import main as cli_main

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "reliability"))
from reliability_helpers import write_frames  # noqa: E402


@pytest.fixture
def runs(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    monkeypatch.setenv("PLACEMATCH_FEATURE_CACHE", str(cache))
    day = write_frames(tmp_path / "day", 40, size=(64, 32), seed=1)
    dusk = write_frames(tmp_path / "dusk", 40, size=(64, 32), seed=2)
    return cache, day, dusk


def _describe(capsys, *args):
    assert cli_main(["describe", *map(str, args)]) == 0
    return capsys.readouterr().out


def test_describe_fills_the_cache_and_align_then_decodes_no_frame(runs, tmp_path, capsys, monkeypatch):
    cache, day, dusk = runs
    out = _describe(capsys, day, dusk)
    assert out.count("described in") == 2 and "hog-blocks at 64x32" in out
    entries = sorted(cache.glob("*.npz"))
    assert len(entries) == 2 and all(str(e) in out for e in entries)
    manifest = json.loads(out.splitlines()[1].split("manifest: ", 1)[1])
    assert manifest["extractor"] == "hog-blocks" and manifest["size"] == [64, 32] and manifest["length"] == 40
    assert len(manifest["frames"]) == 64 and manifest["code"]
    # again: nothing described
    assert _describe(capsys, day).count("already cached") == 1

    def no_decode(*a, **k):
        raise AssertionError("a frame was decoded")

    monkeypatch.setattr(sequences, "_decode", no_decode)
    assert cli_main(["align", "--test", str(day), "--ref", str(dusk), "--out", str(tmp_path / "o"), "--no-plot"]) == 0
    record = json.loads((tmp_path / "o" / "alignment.json").read_text())
    assert record["descriptor_cache"]["hits"] == [True, True]


def test_the_threads_and_the_cache_give_the_descriptors_align_makes(runs, capsys):
    """The stored descriptors are the bytes align() makes from the folder itself (no cache)."""
    from aligner.align import _describe as describe_seq
    from aligner.descriptors import get_extractor

    cache, day, _ = runs
    _describe(capsys, day, "--threads", "2")
    (entry,) = cache.glob("*.npz")
    with np.load(entry, allow_pickle=False) as z:
        stored = z["descriptors"]
    direct = describe_seq(sequences.load_sequence(day, size=(64, 32), threads=1), get_extractor("hog"), "day")
    assert stored.tobytes() == direct.tobytes()


def test_a_changed_frame_is_stale_and_described_again(runs, capsys):
    cache, day, _ = runs
    _describe(capsys, day)
    first = sorted(cache.glob("*.npz"))
    frame = sorted(day.iterdir())[3]
    data = bytearray(frame.read_bytes())
    import cv2

    im = cv2.imread(str(frame), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(frame), 255 - im)
    st = os.stat(frame)
    os.utime(frame, ns=(st.st_atime_ns, st.st_mtime_ns - 10**10))  # an old mtime: the content decides
    out = _describe(capsys, day)
    assert "described in" in out
    assert len(sorted(cache.glob("*.npz"))) == len(first) + 1
    assert data != frame.read_bytes()


@pytest.mark.parametrize("args, message", [
    (["--descriptor", "nope"], "--descriptor 'nope' is unknown"),
    (["--size", "0x3"], "is not WIDTHxHEIGHT"),
    (["--threads", "0"], "--threads: threads must be a positive integer"),
])
def test_bad_arguments_are_named(runs, capsys, args, message):
    _, day, _ = runs
    with pytest.raises(SystemExit) as e:
        cli_main(["describe", str(day), *args])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_a_bad_frame_is_named_before_any_work(runs, capsys):
    cache, day, dusk = runs
    (dusk / "000005.png").write_bytes(b"\x89PNG\r\n\x1a\nshort")
    with pytest.raises(SystemExit) as e:
        cli_main(["describe", str(day), str(dusk)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "000005.png" in err and "truncated" in err
    assert not list(cache.glob("*.npz"))  # the good run was not described either


def test_cache_off_is_refused(runs, capsys, monkeypatch):
    _, day, _ = runs
    monkeypatch.setenv("PLACEMATCH_FEATURE_CACHE", "off")
    with pytest.raises(SystemExit) as e:
        cli_main(["describe", str(day)])
    assert e.value.code == 2 and "descriptor cache is off" in capsys.readouterr().err


def test_threaded_decoding_in_chunks_is_the_serial_stack(tmp_path):
    run = write_frames(tmp_path / "r", 150, size=(64, 32), seed=3)
    one = sequences.load_sequence(run, threads=1).images
    for threads in (2, 3, 8):
        assert sequences.load_sequence(run, threads=threads).images.tobytes() == one.tobytes()
