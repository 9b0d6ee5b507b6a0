"""Issue 27: what cannot fit is refused from the folders' listings and headers alone.

Ten references of 100,000 frames were refused after 123 s and 1.3 GB spent checking and
hashing 1.1 M frame files; now the frame counts come from the listing and the frame size
from one header, so nothing is read whole or decoded before the refusal. Every read of a
frame file is patched to fail here: the refusal must come first."""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import pytest

import aligner.sequences as sequences
from aligner import features, resources
from placeenv.cli import main as cli_main

from reliability_helpers import write_frames

FRAMES = 100_000
#: ext4 allows 65,000 links to one file
LINKS_PER_FILE = 60_000


def _frame_folder(folder: Path, n: int) -> Path:
    """``n`` frames: the first a real 64x32 PNG (its header is read), the rest hard links
    to PNGs (cheap: no bytes written; refused before they would be read)."""
    src = write_frames(folder.parent / f"{folder.name}-src", 1 + n // LINKS_PER_FILE, size=(64, 32))
    sources = sorted(src.iterdir())
    folder.mkdir()
    for i in range(n):
        os.link(sources[i // LINKS_PER_FILE], folder / f"{i:06d}.png")
    return folder


@pytest.fixture(scope="module")
def city(tmp_path_factory):
    """A 100,000-frame run, and ten references and a test run as distinct paths to it
    (symbolic links: each is listed on its own, as ten folders are)."""
    root = tmp_path_factory.mktemp("city")
    run = _frame_folder(root / "run", FRAMES)
    links = []
    for name in ["test"] + [f"ref{i}" for i in range(10)]:
        (root / name).symlink_to(run, target_is_directory=True)
        links.append(root / name)
    return links[0], links[1:]


@pytest.fixture
def no_frame_read(monkeypatch):
    """Every way a frame file's bytes or a descriptor file's rows are read, made to fail."""
    def fail(*a, **k):
        raise AssertionError("a frame or descriptor file was read before the refusal")

    for name in ("_read_frame_file", "_decode", "_whole_bytes", "read_frames"):
        monkeypatch.setattr(sequences, name, fail)
    monkeypatch.setattr(features, "load_features", fail)
    import cv2

    monkeypatch.setattr(cv2, "imdecode", fail)
    monkeypatch.setattr(cv2, "imread", fail)


def test_ten_references_of_100k_frames_refused_before_any_frame_is_read(city, no_frame_read, tmp_path, capsys,
                                                                        monkeypatch):
    """10^11 cells: above the whole-matrix limit the beam search would run, so what must fit
    is the runs themselves (1.1 M frames and their descriptors: about 7 GB); under a 4 GB
    limit that is refused from the listing and one header, and the hint is one that works
    for these inputs (no test stretch helps: the references alone are too big)."""
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "4G")
    test, refs = city
    args = ["align", "--test", str(test), *(a for r in refs for a in ("--ref", str(r))), "--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as e:
        cli_main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"{11 * FRAMES:,} frames of 64x32" in err and "beam search" in err and "Traceback" not in err
    assert "give fewer or shorter references" in err
    assert "--size" not in err and "--k-max" not in err and "localise" not in err
    assert not (tmp_path / "o").exists()


def test_features_of_100k_rows_refused_from_their_headers(city, no_frame_read, tmp_path, capsys, monkeypatch):
    """``--features`` files (sparse: 100,000 x 4096 float32, 1.6 GB each, none written) are
    judged by their .npy headers, memory-mapped, not loaded."""
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "4G")
    test, refs = city
    paths = []
    for name in ["run"] + [f"ref{i}" for i in range(10)]:
        p = tmp_path / f"{name}.npy"
        np.lib.format.open_memmap(p, mode="w+", dtype=np.float32, shape=(FRAMES, 4096))
        paths.append(p)
    args = ["align", "--test", str(test), *(a for r in refs for a in ("--ref", str(r))),
            *(a for p in paths for a in ("--features", str(p))), "--out", str(tmp_path / "o")]
    with pytest.raises(SystemExit) as e:
        cli_main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"ready descriptors of {11 * FRAMES:,} frames" in err and "--size" not in err


def test_memory_refusal_hint_works_for_the_inputs(tmp_path, monkeypatch, no_frame_read):
    """Under MAX_CELLS but over the memory limit: the hint names a test stretch that fits,
    and a stretch of that length passes the same check (still nothing read)."""
    run = _frame_folder(tmp_path / "run", 6000)
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "400M")
    monkeypatch.setattr(resources, "available_memory", lambda: 64 * 2**30)
    with pytest.raises(resources.ResourceError) as e:
        resources.check_global_inputs(run, [run, run], None)
    msg = str(e.value)
    assert "would need about" in msg and "PLACEMATCH_MAX_MEMORY" in msg
    fit = int(re.search(r"stretches of at most ([\d,]+) frames", msg).group(1).replace(",", ""))
    assert 50 <= fit < 6000
    stretch = _frame_folder(tmp_path / "stretch", fit)
    assert resources.check_global_inputs(stretch, [run, run], None) == (fit, [6000, 6000])
    longer = _frame_folder(tmp_path / "longer", fit + 50)
    with pytest.raises(resources.ResourceError):
        resources.check_global_inputs(longer, [run, run], None)


def test_size_is_hinted_only_where_the_frames_are_most_of_it(tmp_path, monkeypatch, no_frame_read):
    run = _frame_folder(tmp_path / "run", 300)
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "300M")
    monkeypatch.setattr(resources, "available_memory", lambda: 64 * 2**30)
    with pytest.raises(resources.ResourceError) as e:
        resources.check_global_inputs(run, [run], (2000, 1000))
    hint = str(e.value).split(": ")[-1]
    size = re.search(r"--size (\d+)x(\d+)", hint)
    assert size, hint
    w, h = int(size.group(1)), int(size.group(2))
    assert resources.check_global_inputs(run, [run], (w, h)) == (300, [300])


def test_stale_or_unreadable_features_header_is_named(tmp_path):
    run = write_frames(tmp_path / "day", 12, size=(64, 32))
    stale = tmp_path / "stale.npy"
    np.save(stale, np.zeros((10, 8), np.float32))
    with pytest.raises(features.FeaturesError, match=r"stale\.npy.*10 rows but the run has 12 frames.*stale"):
        resources.check_global_inputs(run, [run], None, features=[stale, stale])
    bad = tmp_path / "bad.npy"
    bad.write_bytes(b"\x93NUMPY\x01\x00garbage")
    with pytest.raises(features.FeaturesError, match=r"bad\.npy has no readable \.npy header"):
        features.features_header(bad)
    ints = tmp_path / "ints.npy"
    np.save(ints, np.zeros((12, 8), np.int64))
    with pytest.raises(features.FeaturesError, match=r"ints\.npy must be float"):
        features.features_header(ints, 12)


def test_unreadable_frame_header_falls_back_to_one_frame(tmp_path):
    """A header that does not tell the size (here a BMP) costs one frame's read, not a refusal."""
    import cv2

    folder = tmp_path / "bmp"
    folder.mkdir()
    for i in range(5):
        cv2.imwrite(str(folder / f"{i}.bmp"), np.full((32, 64), i * 40, np.uint8))
    assert resources.check_global_inputs(folder, [folder], None) == (5, [5])


def test_localise_refuses_the_same_before_reading(city, tmp_path, capsys, monkeypatch):
    """localise runs align's checks for every test run first: the same refusal, naming the run."""
    _, refs = city
    mapped = tmp_path / "map"
    mapped.mkdir()
    for r in refs:  # (localise counts links to one folder as one reference: 100,000 frames)
        (mapped / r.name).symlink_to(r, target_is_directory=True)
    test = _frame_folder(tmp_path / "walk", 2_100)  # 2,100 x 100,000 cells: the beam search's
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "300M")  # the runs (0.7 GB) do not fit
    for name in ("_read_frame_file", "_decode", "read_frames"):
        monkeypatch.setattr(sequences, name, lambda *a, **k: pytest.fail("a frame was read before the refusal"))
    with pytest.raises(SystemExit) as e:
        cli_main(["localise", "--map", str(mapped), "--test", str(test), "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"test run {test}" in err and "beam search" in err, err
    assert "give fewer or shorter references" in err


def test_velocity_band_refusal_names_no_k_max(tmp_path, capsys, monkeypatch):
    """The velocity path's band is its own: an integer --k-max would drop it, so the hint
    does not offer one (issue 27)."""
    run = write_frames(tmp_path / "day", 30, size=(64, 32))
    ref = write_frames(tmp_path / "dusk", 30, size=(64, 32), seed=1)
    monkeypatch.setenv("PLACEMATCH_MAX_MEMORY", "1K")
    with pytest.raises(SystemExit) as e:
        cli_main(["align", "--formulation", "velocity", "--test", str(run), "--ref", str(ref),
                  "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "would need about" in err and "--k-max" not in err
