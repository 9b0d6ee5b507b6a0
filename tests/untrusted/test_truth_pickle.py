"""Issue 25, item 1: a truth ``.npy`` never runs code from the file (VPR-Bench's object arrays
are read by a restricted unpickler), refused with exit 2 naming the file."""
from __future__ import annotations

import io
import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest

from aligner.truth import RunFrames, TruthFileError, load_npy_restricted, read_vprbench
from placeenv.cli import main as cli

TEST = RunFrames.of_length("query", 4)
REF = RunFrames.of_length("ref", 8)


class _WritesMarker:
    """What an attacker pickles: unpickling it calls ``open(marker, "w")`` (creates the file)."""

    def __init__(self, marker: Path) -> None:
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _npy_with_pickle(path: Path, payload: object, shape: tuple[int, ...] = (2, 2)) -> Path:
    """A .npy whose header says an object array and whose body is ``pickle.dumps(payload)``."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|O", "fortran_order": False, "shape": shape})
    path.write_bytes(buf.getvalue() + pickle.dumps(payload, protocol=3))
    return path


def _malicious_files(tmp_path: Path, marker: Path) -> list[Path]:
    # 1: the whole body is the attacker's object; 2: a real object array with one element the
    # attacker's (what np.save writes for it)
    arr = np.empty((2, 2), dtype=object)
    arr[0, 0], arr[0, 1], arr[1, 0], arr[1, 1] = 0, [1], 1, _WritesMarker(marker)
    inner = tmp_path / "inner.npy"
    np.save(inner, arr, allow_pickle=True)
    return [_npy_with_pickle(tmp_path / "whole.npy", _WritesMarker(marker)), inner]


def test_a_pickled_object_in_a_truth_file_is_never_run(tmp_path):
    marker = tmp_path / "PWNED"
    for f in _malicious_files(tmp_path, marker):
        with pytest.raises(TruthFileError, match=r"names (io|builtins)\.open") as e:
            read_vprbench(f, TEST, [REF])
        assert str(f) in str(e.value)
        assert not marker.exists()


@pytest.mark.parametrize("module, name", [
    ("numpy.core.multiarray", "scalar"), ("os", "system"), ("numpy", "load"), ("builtins", "eval"),
])
def test_only_the_three_numpy_globals_are_admitted(tmp_path, module, name):
    body = f"c{module}\n{name}\n(tR.".encode()  # protocol 0: GLOBAL then an empty call
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|O", "fortran_order": False, "shape": (1,)})
    f = tmp_path / "g.npy"
    f.write_bytes(buf.getvalue() + body)
    with pytest.raises(TruthFileError, match=rf"{f}.*names {module}\.{name}"):
        load_npy_restricted(f)


def test_ndarray_cannot_be_called_to_allocate(tmp_path):
    # ndarray((10**12,)) from a file would ask for a terabyte; the reader's ndarray is a token
    body = b"cnumpy\nndarray\n(I1000000000000\ntR."
    f = _npy_with_pickle(tmp_path / "big.npy", None)
    f.write_bytes(f.read_bytes()[:-len(pickle.dumps(None, protocol=3))] + body)
    with pytest.raises(TruthFileError, match=str(f)):
        load_npy_restricted(f)


def test_a_numeric_header_claiming_more_than_the_file_holds(tmp_path):
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<i8", "fortran_order": False, "shape": (10**9, 2)})
    f = tmp_path / "liar.npy"
    f.write_bytes(buf.getvalue() + b"\0" * 16)
    with pytest.raises(TruthFileError, match="more than the file holds"):
        load_npy_restricted(f)


def test_real_object_arrays_still_load(tmp_path):
    # what VPR-Bench writes: ints and lists, also numpy arrays inside (numpy 2 names numpy._core)
    arr = np.empty((4, 2), dtype=object)
    rows = [(0, [0, 1]), (1, np.array([2, 3])), (2, []), (3, [7])]
    for r, (q, m) in enumerate(rows):
        arr[r, 0], arr[r, 1] = q, m
    f = tmp_path / "ground_truth_new.npy"
    np.save(f, arr, allow_pickle=True)
    gt = read_vprbench(f, TEST, [REF])
    assert gt.has_true_match().tolist() == [True, True, False, True]
    assert gt.is_correct(np.zeros(4, int), np.array([1, 3, 0, 7])).tolist() == [True, True, False, True]
    # numpy 1.x's module name for _reconstruct is admitted too
    g = tmp_path / "np1.npy"
    np.save(g, arr, allow_pickle=True)
    data = g.read_bytes()
    hdr = data.index(b"\n") + 1
    old = pickle.dumps(arr, protocol=3).replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
    g.write_bytes(data[:hdr] + old)
    assert read_vprbench(g, TEST, [REF]).has_true_match().tolist() == [True, True, False, True]


def _vprbench_folder(root: Path, truth_writer) -> Path:
    for sub, n in (("query", 4), ("ref", 8)):
        (root / sub).mkdir(parents=True)
        rng = np.random.default_rng(n)
        for k in range(n):
            cv2.imwrite(str(root / sub / f"{k:04d}.png"), rng.integers(0, 255, (24, 32), dtype=np.uint8))
    truth_writer(root / "ground_truth_new.npy")
    return root


def test_compare_dataset_refuses_a_malicious_truth_file_with_exit_2(tmp_path, capsys):
    marker = tmp_path / "PWNED"
    root = _vprbench_folder(tmp_path / "vpr", lambda p: _npy_with_pickle(p, _WritesMarker(marker)))
    with pytest.raises(SystemExit) as e:
        cli(["compare", "--dataset", str(root), "--methods", "nearest", "--out", str(tmp_path / "out"), "--quiet"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert str(root / "ground_truth_new.npy") in err and ".open, and only numpy arrays" in err
    assert not marker.exists() and not (tmp_path / "out").exists()


def test_the_env_refuses_a_malicious_truth_file(tmp_path):
    gym = pytest.importorskip("gymnasium")
    import placeenv  # noqa: F401 (registers PlaceMatch-v0)

    marker = tmp_path / "PWNED"
    root = _vprbench_folder(tmp_path / "vpr", lambda p: _npy_with_pickle(p, _WritesMarker(marker)))
    with pytest.raises(TruthFileError, match=str(root / "ground_truth_new.npy")):
        gym.make("PlaceMatch-v0", dataset=str(root)).reset(seed=0)
    assert not marker.exists()
