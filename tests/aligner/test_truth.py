"""Ground truth from files: each format parsed, and rejected with the row named when malformed."""
from __future__ import annotations

import numpy as np
import pytest

from aligner.metrics import GroundTruth
from aligner.truth import (
    RunFrames,
    TruthFileError,
    detect_format,
    load_truth,
    read_correspondence,
    read_positions,
    read_vprbench,
    to_metres,
)

TEST = RunFrames("test", tuple(f"t{k:03d}.png" for k in range(5)))
REF = RunFrames("ref", tuple(f"r{k:03d}.png" for k in range(10)))
REF2 = RunFrames("ref2", tuple(f"q{k:03d}.png" for k in range(4)))


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_sets_truth_scores_any_listed_frame_within_tolerance():
    gt = GroundTruth.from_sets([[[2, 7], [], [4]]], tolerance=1)
    assert gt.kind == "sets"
    np.testing.assert_array_equal(gt.has_true_match(), [True, False, True])
    ref = np.zeros(3, dtype=int)
    np.testing.assert_array_equal(gt.is_correct(ref, np.array([6, 0, 5])), [True, False, True])
    np.testing.assert_array_equal(gt.is_correct(ref, np.array([4, 0, 2])), [False, False, False])
    np.testing.assert_array_equal(gt.with_tolerance(0).is_correct(ref, np.array([7, 0, 5])), [True, False, False])


def test_correspondence_csv_indices_names_several_frames_and_references(tmp_path):
    p = write(tmp_path, "c.csv", "test_frame,ref,ref_frame\n0,ref,0\n1,ref,r002.png;r003.png\nt003,ref2,3\n\n4,0,9\n")
    gt = read_correspondence(p, TEST, [REF, REF2], tolerance=0)
    assert gt.num_queries == 5 and gt.num_references == 2
    np.testing.assert_array_equal(gt.has_true_match(), [True, True, False, True, True])
    refs, frames = np.array([0, 0, 0, 1, 0]), np.array([0, 3, 0, 3, 9])
    np.testing.assert_array_equal(gt.is_correct(refs, frames), [True, True, False, True, True])
    # the right frame in the wrong reference is wrong
    assert not gt.is_correct(np.array([1, 0, 0, 0, 0]), np.array([0, 3, 0, 3, 9]))[0]
    assert detect_format(p) == "correspondence"
    assert load_truth(p, TEST, [REF, REF2]).tolerance == 2  # the stated default


@pytest.mark.parametrize("text, fragment", [
    ("test_frame,ref_frame\n0,1\n7,2\n", "line 3: frame 7 is outside run 'test'"),
    ("test_frame,ref_frame\n0,1\n1,abc\n", "line 3: 'abc' is neither a frame index"),
    ("test_frame,ref_frame\n0,1\n1,\n", "line 3: no reference frame"),
    ("test_frame,ref_frame\n0,1,2\n", "line 2: 3 fields"),
    ("frame,other\n0,1\n", "needs columns test_frame and ref_frame"),
    ("test_frame,ref_frame\n", "no rows"),
])
def test_correspondence_csv_malformed(tmp_path, text, fragment):
    p = write(tmp_path, "bad.csv", text)
    with pytest.raises(TruthFileError, match=fragment.replace("(", r"\(")) as e:
        read_correspondence(p, TEST, [REF])
    assert str(p) in str(e.value)


def test_spreadsheet_csv_with_byte_order_mark(tmp_path):
    p = tmp_path / "excel.csv"
    p.write_bytes("\ufeffTest_Frame, Ref_Frame\r\n0,1\r\n".encode("utf-8"))
    assert read_correspondence(p, TEST, [REF], tolerance=0).true_frame.tolist() == [[1, -1, -1, -1, -1]]


def test_correspondence_needs_ref_column_with_two_references(tmp_path):
    p = write(tmp_path, "c.csv", "test_frame,ref_frame\n0,1\n")
    with pytest.raises(TruthFileError, match="line 2: 2 references"):
        read_correspondence(p, TEST, [REF, REF2])


def vprbench_file(tmp_path, rows, name="ground_truth_new.npy"):
    arr = np.empty((len(rows), 2), dtype=object)
    for r, (q, refs) in enumerate(rows):
        arr[r, 0], arr[r, 1] = q, list(refs)
    p = tmp_path / name
    np.save(p, arr, allow_pickle=True)
    return p


def test_vprbench_npy(tmp_path):
    p = vprbench_file(tmp_path, [(0, [0, 1]), (1, [1, 2, 3]), (2, []), (3, [5]), (4, [8, 9])])
    assert detect_format(p) == "vprbench"
    gt = load_truth(p, TEST, [REF])
    assert gt.tolerance == 0  # the lists are the truth
    np.testing.assert_array_equal(gt.has_true_match(), [True, True, False, True, True])
    np.testing.assert_array_equal(gt.is_correct(np.zeros(5, int), np.array([1, 3, 0, 4, 8])),
                                  [True, True, False, False, True])
    # one list per query is accepted too
    lists = np.empty(5, dtype=object)
    for k, v in enumerate([[0], [1], [2], [3], [4]]):
        lists[k] = v
    np.save(tmp_path / "lists.npy", lists, allow_pickle=True)
    assert read_vprbench(tmp_path / "lists.npy", TEST, [REF]).true_frame.tolist() == [[0, 1, 2, 3, 4]]


@pytest.mark.parametrize("rows, fragment", [
    ([(0, [0]), (9, [1])], "row 1: query index 9 is outside"),
    ([(0, [0]), (1, [10])], "row 1: reference indices [10]"),
    ([(0, [0]), (1, ["x"])], "row 1: reference indices"),
])
def test_vprbench_malformed(tmp_path, rows, fragment):
    p = vprbench_file(tmp_path, rows)
    with pytest.raises(TruthFileError, match=fragment.replace("[", r"\[").replace("]", r"\]")):
        read_vprbench(p, TEST, [REF])


def test_vprbench_not_an_npy(tmp_path):
    p = write(tmp_path, "ground_truth_new.npy", "not numpy")
    with pytest.raises(TruthFileError, match="not a readable .npy"):
        read_vprbench(p, TEST, [REF])


def test_positions_csv_metres_unequal_lengths(tmp_path):
    lines = ["run,frame,x,y"]
    lines += [f"test,{k},{4.0 * k},0" for k in range(5)]
    lines += [f"ref,r{k:03d}.png,{2.0 * k},0.5" for k in range(10)]
    p = write(tmp_path, "pos.csv", "\n".join(lines) + "\n")
    assert detect_format(p) == "positions"
    gt = load_truth(p, TEST, [REF], tolerance_m=1.0)
    assert gt.is_metric
    np.testing.assert_array_equal(gt.true_frame, [[0, 2, 4, 6, 8]])
    np.testing.assert_allclose(gt.error_m(np.zeros(5, int), np.array([0, 2, 4, 6, 9])), [0.5] * 4 + [np.hypot(2, 0.5)])


def test_positions_lat_lon_to_metres(tmp_path):
    # 0.001 degree of latitude is 111.2 m; of longitude at 60 degrees, half that
    lines = ["latitude,longitude", "60.000,10.000", "60.001,10.000", "60.001,10.002"]
    p = write(tmp_path, "gps.csv", "\n".join(lines) + "\n")
    run = RunFrames.of_length("a", 3)
    pos = read_positions(p, [run])
    (m,) = to_metres([pos["a"]])
    d = np.linalg.norm(np.diff(m, axis=0), axis=1)
    np.testing.assert_allclose(d, [111.19, 111.19], rtol=2e-3)


@pytest.mark.parametrize("text, fragment", [
    ("run,x,y\ntest,0,0\nnope,1,1\n", "line 3: run 'nope'"),
    ("run,x,y\ntest,0,zero\n", "line 2: y 'zero' is not a number"),
    ("run,lat,lon\ntest,95,0\n", "line 2: (95.0, 0.0) is not a latitude"),
    ("run,frame,x,y\ntest,0,0,0\ntest,0,1,1\n", "line 3: a second position for frame 0"),
    ("run,x,y\ntest,0,0\n", "run 'test' has 5 frames but positions for 1"),
    ("run,a,b\ntest,0,0\n", "needs columns x,y"),
])
def test_positions_malformed(tmp_path, text, fragment):
    p = write(tmp_path, "p.csv", text)
    with pytest.raises(TruthFileError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        read_positions(p, [TEST, REF])


def test_unknown_csv(tmp_path):
    p = write(tmp_path, "what.csv", "a,b\n1,2\n")
    with pytest.raises(TruthFileError, match="neither a correspondence"):
        detect_format(p)


def test_judge_one_agrees_with_is_correct(tmp_path):
    rng = np.random.default_rng(0)
    from aligner.truth import judge_one

    for gt in (GroundTruth.from_sets([[[1, 2], [], [7]], [[0], [3], []]], tolerance=1),
               GroundTruth.from_frames([[1, -1, 7], [0, 3, 4]], tolerance=1),
               GroundTruth.from_positions(rng.random((3, 2)) * 4, [rng.random((9, 2)) * 4] * 2, 1.0)):
        for _ in range(40):
            ref, frame = rng.integers(0, 2, 3), rng.integers(0, 9, 3)
            expected = gt.is_correct(ref, frame)
            for j in range(3):
                assert judge_one(gt, j, int(ref[j]), int(frame[j]))[1] == expected[j]
