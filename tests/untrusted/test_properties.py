"""Issue 25, property tests: any dataset.json, truth CSV or truth .npy either loads or is
refused with an error naming the file (and, for dataset.json, the field); never another
exception, and never a read outside the dataset."""
from __future__ import annotations

import io
import json
import os
import pickle
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from aligner.commands.localise import LocaliseError, find_runs
from aligner.datasets import DatasetLayoutError, open_dataset
from aligner.truth import RunFrames, TruthFileError, load_truth
from scenes.dataset import POSE_FIELDS, DatasetError, load_dataset

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])

# --------------------------------------------------------------------------- opens, audited

_AUDIT: dict[str, list[str] | None] = {"opened": None}


def _hook(event: str, args: tuple) -> None:
    if _AUDIT["opened"] is not None and event in ("open", "os.scandir", "os.listdir") and args:
        path = args[0]
        if isinstance(path, (str, bytes, os.PathLike)):
            _AUDIT["opened"].append(os.fsdecode(path))


sys.addaudithook(_hook)  # audit hooks cannot be removed: this one records only while asked


def _opened_during(fn):
    _AUDIT["opened"] = []
    try:
        return fn(), _AUDIT["opened"]
    except Exception as e:  # noqa: BLE001 - returned to be judged by the property
        return e, _AUDIT["opened"]
    finally:
        _AUDIT["opened"] = None


# --------------------------------------------------------------------------- a dataset on disk

def _run(folder: Path, n: int = 2) -> None:
    (folder / "frames").mkdir(parents=True)
    for k in range(n):
        cv2.imwrite(str(folder / "frames" / f"{k:06d}.png"), np.full((12, 16), 40 * k, np.uint8))
    rows = [",".join(POSE_FIELDS)] + [",".join([str(k)] + [f"{0.5 * k:.6f}"] * 7) for k in range(n)]
    (folder / "poses.csv").write_text("\n".join(rows) + "\n")
    (folder / "run.json").write_text(json.dumps({"complete": True, "num_frames": n, "name": folder.name}))


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    base = tmp_path_factory.mktemp("prop")
    root = base / "ds"
    for name in ("a", "b"):
        _run(root / name)
    _run(base / "outside")  # a complete run one level up: what "../outside" would read
    (root / "linked").symlink_to(base / "outside")
    return root


RUN_NAMES = st.one_of(
    st.sampled_from(["a", "b", "../outside", "linked", str(Path("/") / "etc"), "", ".", "..", ".hidden", "a/b",
                     "a\\b", "nope"]),
    st.text(max_size=6), st.integers(-2, 3), st.none(), st.booleans(), st.floats(allow_nan=True),
)
JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=5),
                    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=5), kids, max_size=3),
                    max_leaves=8)
META = st.one_of(
    st.fixed_dictionaries({"runs": st.one_of(st.lists(RUN_NAMES, max_size=4), st.none(), JSON),
                           "test": st.one_of(RUN_NAMES, JSON)},
                          optional={"synchronised": JSON, "fps": st.one_of(JSON, st.floats()), "size": JSON,
                                    "seed": JSON, "config": JSON, "real": JSON}),
    JSON,
)


def _dataset_text(meta) -> st.SearchStrategy:
    return st.sampled_from([json.dumps(meta), json.dumps(meta)[:-1], "NaN", "{\"runs\": [NaN]}", "\xff"])


@SETTINGS
@given(meta=META, mangle=st.sampled_from(["json", "cut", "nan", "bytes"]))
def test_any_dataset_json_loads_or_is_refused_naming_file_and_field(dataset, meta, mangle):
    f = dataset / "dataset.json"
    text = {"json": json.dumps(meta), "cut": json.dumps(meta)[:-1], "nan": '{"runs": ["a", NaN], "test": "a"}'}.get(mangle)
    f.write_bytes(text.encode() if text is not None else b"\xff\xfe{}")
    inside = str(dataset.resolve())
    for reader, errors in ((load_dataset, DatasetError), (open_dataset, DatasetLayoutError),
                           (lambda r: find_runs(r, "--map"), LocaliseError)):
        result, opened = _opened_during(lambda: reader(dataset))
        outside = [p for p in opened if not str(Path(p).resolve()).startswith(inside)]
        assert not outside, (reader, outside)
        if isinstance(result, Exception):
            assert isinstance(result, errors), repr(result)  # never a TypeError / KeyError traceback
            msg = str(result)
            assert str(dataset) in msg, msg
            if "dataset.json" in msg:
                assert "field" in msg or "not valid JSON" in msg or "not UTF-8" in msg, msg
        else:
            names = (set(result.runs) if hasattr(result, "runs") else
                     {result.test_name, *result.names} if hasattr(result, "names") else
                     {Path(p).parent.name for p in result})
            assert names <= {"a", "b"}, names


def test_the_named_traps_are_refused_with_their_field(dataset):
    f = dataset / "dataset.json"
    for meta, fragment in [
        ({"runs": ["a", "../outside"], "test": "a"}, "field 'runs[1]' '../outside' is a path"),
        ({"runs": ["a", "/etc"], "test": "a"}, "field 'runs[1]' '/etc' is a path"),
        ({"runs": None, "test": "a"}, "field 'runs' must be a non-empty list"),
        (["a", "b"], "the top level must be an object with the fields"),
        ({"runs": ["a", "b", "a"], "test": "a"}, "field 'runs[2]' repeats run 'a'"),
        ({"runs": ["a", "linked"], "test": "a"}, "is a link"),
    ]:
        f.write_text(json.dumps(meta))
        for reader in (load_dataset, open_dataset):
            with pytest.raises(ValueError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
                reader(dataset)


def test_nan_in_poses_csv_is_refused_naming_line_and_column(tmp_path):
    root = tmp_path / "ds"
    _run(root / "a")
    _run(root / "b")
    (root / "dataset.json").write_text(json.dumps({"runs": ["a", "b"], "test": "a"}))
    poses = root / "b" / "poses.csv"
    lines = poses.read_text().splitlines()
    cells = lines[2].split(",")
    cells[3] = "nan"  # x of frame 1
    lines[2] = ",".join(cells)
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetError, match=rf"poses file {poses}, line 3: x is 'nan', not a finite number"):
        load_dataset(root)
    cells[3], cells[2] = "1.0", "inf"  # s, which the aligner's layout reads
    lines[2] = ",".join(cells)
    poses.write_text("\n".join(lines) + "\n")
    with pytest.raises(DatasetLayoutError, match=rf"poses file {poses}, line 3: s is 'inf', not a finite number"):
        open_dataset(root)


# --------------------------------------------------------------------------- truth files

TEST = RunFrames("test", tuple(f"t{k}.png" for k in range(4)))
REF = RunFrames("ref", tuple(f"r{k}.png" for k in range(6)))
CELL = st.one_of(st.sampled_from(["0", "1", "3", "5", "9", "-1", "t1", "r2.png", "nan", "inf", "1e400", "x", "",
                                  "0;1", "1|2 3", "ref", "test", "1.5", "90", "200", "\"", "\ufeff"]),
                 st.text(max_size=4))
HEADER = st.lists(st.sampled_from(["test_frame", "ref_frame", "ref", "query", "match", "run", "frame", "x", "y",
                                   "lat", "lon", "other"]), min_size=1, max_size=4)


@SETTINGS
@given(header=HEADER, rows=st.lists(st.lists(CELL, min_size=1, max_size=4), max_size=5),
       sep=st.sampled_from([",", ";"]), raw=st.binary(max_size=3))
def test_any_truth_csv_loads_or_is_refused_naming_the_file(tmp_path, header, rows, sep, raw):
    p = tmp_path / "truth.csv"
    p.write_bytes(("\n".join(sep.join(r) for r in [header, *rows]) + "\n").encode() + raw)
    result, _ = _opened_during(lambda: load_truth(p, TEST, [REF]))
    if isinstance(result, Exception):
        assert isinstance(result, TruthFileError), repr(result)
        assert str(p) in str(result)


ELEMENT = st.recursive(
    st.one_of(st.integers(-3, 8), st.floats(), st.sampled_from([10**30, True, None, "2", b"x", 2.0])),
    lambda kids: st.lists(kids, max_size=3) | st.tuples(kids, kids), max_leaves=6)


def _npy(rows, two_columns: bool) -> bytes:
    arr = np.empty((len(rows), 2) if two_columns else (len(rows),), dtype=object)
    for k, r in enumerate(rows):
        if two_columns:
            arr[k, 0], arr[k, 1] = r
        else:
            arr[k] = r[1]
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=True)
    return buf.getvalue()


@SETTINGS
@given(rows=st.lists(st.tuples(ELEMENT, ELEMENT), max_size=5), two=st.booleans(),
       damage=st.sampled_from(["none", "cut", "flip", "tail", "numeric", "garbage"]), where=st.integers(0, 10**6),
       junk=st.binary(max_size=8))
def test_any_truth_npy_loads_or_is_refused_naming_the_file(tmp_path, rows, two, damage, where, junk):
    data = _npy(rows, two)
    if damage == "cut":
        data = data[: where % (len(data) + 1)]
    elif damage == "flip":
        k = where % len(data)
        data = data[:k] + bytes([data[k] ^ 0x5A]) + data[k + 1:]
    elif damage == "tail":
        data = data + junk
    elif damage == "numeric":
        buf = io.BytesIO()
        np.save(buf, np.array([[where % 4, where % 7]] * 3, dtype=np.int64))
        data = buf.getvalue()
    elif damage == "garbage":
        data = junk + pickle.dumps(rows)
    p = tmp_path / "ground_truth_new.npy"
    p.write_bytes(data)
    result, _ = _opened_during(lambda: load_truth(p, TEST, [REF]))
    if isinstance(result, Exception):
        assert isinstance(result, TruthFileError), repr(result)
        assert str(p) in str(result)
