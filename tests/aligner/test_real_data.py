"""Real-data inputs: dataset layouts, truth files with unequal lengths, --features, native size,
--size reaching max-flow, method specs. Small fixtures made here plus the shared Gardens Point runs."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from aligner.compare import CompareError, parse_method_spec, split_method_list
from aligner.datasets import DatasetLayoutError, detect_layout, open_dataset
from aligner.descriptors import get_extractor
from aligner.sequences import load_sequence, working_size
from placeenv.cli import main as cli

M = 30


def pano(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = gaussian_filter(rng.random((32, 64 + 4 * 2 * M, 3)), sigma=(2, 2, 0))
    return (p - p.min()) / (p.max() - p.min())


def write_frames(folder: Path, starts: list[int], gain: float = 1.0, noise: float = 0.03, seed: int = 0,
                 width: int = 64) -> Path:
    """A camera sliding along one panorama: frame k shows columns starts[k]..starts[k]+width."""
    p, rng = pano(), np.random.default_rng(seed)
    folder.mkdir(parents=True)
    for k, x in enumerate(starts):
        im = np.clip((p[:, x : x + width] * gain + noise * rng.standard_normal((32, width, 3))) * 255, 0, 255)
        cv2.imwrite(str(folder / f"img{k:04d}.png"), im.astype(np.uint8)[..., ::-1])
    return folder


def vprbench(root: Path, test_every: int = 2) -> Path:
    """VPR-Bench layout: ref = M places, query = every second place, truth lists ±1 frame."""
    write_frames(root / "ref", [4 * k for k in range(M)], seed=1)
    q = list(range(0, M, test_every))
    write_frames(root / "query", [4 * k + 1 for k in q], gain=0.8, seed=2)
    gt = np.empty((len(q), 2), dtype=object)
    for r, k in enumerate(q):
        gt[r, 0], gt[r, 1] = r, [i for i in (k - 1, k, k + 1) if 0 <= i < M]
    np.save(root / "ground_truth_new.npy", gt, allow_pickle=True)
    return root


def run_cli(args: list[str]) -> int:
    return cli(args)


def table(out: Path) -> dict:
    return json.loads((out / "table.json").read_text())


# --------------------------------------------------------------------------- layouts


def test_vprbench_through_compare_dataset(tmp_path):
    root = vprbench(tmp_path / "vpr")
    assert detect_layout(root) == "vpr-bench"
    out = tmp_path / "out"
    assert run_cli(["compare", "--dataset", str(root), "--conf", "wide", "--methods", "nearest,random",
                    "--out", str(out), "--quiet"]) == 0
    data = table(out)
    assert data["ground_truth"] == {"kind": "sets", "tolerance": 0.0, "unit": "frames"}
    rows = {r["name"]: r for r in data["rows"]}
    assert rows["nearest"]["queries"] == M // 2 and rows["nearest"]["with_true_match"] == M // 2
    assert data["inputs"]["reference_frames"] == [M]  # unequal lengths: 15 queries, 30 references
    # the easy panorama: single-frame matching finds the place; a random guess over 30 frames does not
    assert rows["nearest"]["recall@1"] >= 0.9 > rows["random"]["recall@1"] + 0.5


def test_runs_folder_with_positions_and_correspondence(tmp_path):
    root = tmp_path / "runs"
    write_frames(root / "day", [4 * k for k in range(M)], seed=1)
    write_frames(root / "query" / "frames", [8 * k for k in range(M // 2)], gain=0.8, seed=2)
    with open(root / "positions.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "frame", "x", "y"])
        w.writerows([["day", f"img{k:04d}.png", 2.0 * k, 0] for k in range(M)])
        w.writerows([["query", k, 4.0 * k, 0.3] for k in range(M // 2)])
    ds = open_dataset(root)
    assert (ds.layout, ds.test_name, ds.names) == ("runs", "query", ["day"])
    gt = ds.ground_truth(tolerance_m=1.0)
    assert gt.is_metric and gt.true_frame.tolist() == [[2 * k for k in range(M // 2)]]
    out = tmp_path / "out"
    assert run_cli(["compare", "--dataset", str(root), "--conf", "wide", "--methods", "nearest",
                    "--tolerance-m", "2.5", "--out", str(out), "--quiet"]) == 0
    row = table(out)["rows"][0]
    assert row["recall@1"] >= 0.9 and row["mean_error_m"] < 2.5
    # the same runs judged by a correspondence file instead (given explicitly)
    corr = tmp_path / "c.csv"
    corr.write_text("test_frame,ref_frame\n" + "".join(f"{k},{2 * k}\n" for k in range(M // 2)))
    ds2 = open_dataset(root, truth=corr)
    assert ds2.ground_truth().kind == "sets" and ds2.ground_truth().tolerance == 2


def test_a_root_correspondence_file_is_not_read_for_another_test_run(tmp_path):
    # correspondence.csv pairs the layout's test run ("query") with the others: for
    # --test-run day it would score against the wrong frames, so it is refused, named
    root = tmp_path / "runs"
    write_frames(root / "day", [4 * k for k in range(M)], seed=1)
    write_frames(root / "dusk", [4 * k for k in range(M)], gain=0.9, seed=3)
    write_frames(root / "query", [8 * k for k in range(M // 2)], gain=0.8, seed=2)
    (root / "correspondence.csv").write_text(
        "test_frame,ref_frame,ref\n" + "".join(f"{k},{2 * k},{r}\n" for k in range(M // 2) for r in ("day", "dusk")))
    assert open_dataset(root).ground_truth().kind == "sets"  # its own test run: read
    assert open_dataset(root, test_run="query").test_name == "query"
    with pytest.raises(DatasetLayoutError, match=r"correspondence.csv pairs the frames of test run 'query'.*'day'"):
        open_dataset(root, test_run="day")
    # a truth file given for that test run is the user's statement: taken
    mine = tmp_path / "day_truth.csv"
    mine.write_text("test_frame,ref_frame,ref\n0,0,dusk\n")
    assert open_dataset(root, truth=mine, test_run="day").ground_truth().has_true_match().sum() == 1
    assert open_dataset(root, truth="synchronised", test_run="day").test_name == "day"


def test_layout_errors_name_the_folder(tmp_path):
    write_frames(tmp_path / "only", [0, 4, 8])
    with pytest.raises(DatasetLayoutError, match="no known layout"):
        open_dataset(tmp_path)
    write_frames(tmp_path / "second", [0, 4, 8])
    with pytest.raises(DatasetLayoutError, match="no truth file"):
        open_dataset(tmp_path)
    with pytest.raises(DatasetLayoutError, match="test run 'x' is not in dataset"):
        (tmp_path / "truth.csv").write_text("test_frame,ref_frame\n0,0\n")
        open_dataset(tmp_path, test_run="x")


def test_gardens_point_folder_as_synchronised_runs(gardens_point, tmp_path, capsys):
    # the paper's Gardens Point setting in one command: the folder of runs, frame j = frame j
    with pytest.raises(SystemExit):
        cli(["compare", "--dataset", str(gardens_point), "--out", str(tmp_path / "x"), "--quiet"])
    assert "--truth synchronised" in capsys.readouterr().err
    out = tmp_path / "gp"
    assert run_cli(["compare", "--dataset", str(gardens_point), "--truth", "synchronised", "--test-run", "day_left",
                    "--methods", "nearest,random", "--size", "64x36", "--out", str(out), "--quiet"]) == 0
    data = table(out)
    assert data["references"] == ["day_right", "night_right"]
    assert data["ground_truth"] == {"kind": "frames", "tolerance": 2.0, "unit": "frames"}
    rows = {r["name"]: r for r in data["rows"]}
    assert rows["nearest"]["with_true_match"] == 200 and rows["nearest"]["recall@1"] > rows["random"]["recall@1"]


# --------------------------------------------------------------------------- Gardens Point re-timed


@pytest.fixture(scope="module")
def retimed(gardens_point, tmp_path_factory):
    """Every second frame of day_left (links, nothing copied) and its exact truth against day_right."""
    root = tmp_path_factory.mktemp("retimed")
    test = root / "day_left_x2"
    test.mkdir()
    for j in range(100):
        (test / f"Image{j:03d}.jpg").symlink_to(gardens_point / "day_left" / f"Image{2 * j:03d}.jpg")
    truth = root / "truth.csv"
    truth.write_text("test_frame,ref_frame\n" + "".join(f"Image{j:03d}.jpg,Image{2 * j:03d}.jpg\n" for j in range(100)))
    return test, gardens_point / "day_right", truth


def test_retimed_gardens_point_unequal_lengths(retimed, tmp_path, capsys):
    test, ref, truth = retimed
    out = tmp_path / "out"
    # without a truth file unequal lengths are refused, naming the way out
    with pytest.raises(SystemExit) as e:
        cli(["compare", "--test", str(test), "--ref", str(ref), "--out", str(out), "--quiet"])
    assert e.value.code == 2 and "give --truth FILE" in capsys.readouterr().err
    assert run_cli(["compare", "--test", str(test), "--ref", str(ref), "--truth", str(truth), "--conf", "wide",
                    "--methods", "nearest,random", "--size", "160x90", "--out", str(out), "--quiet"]) == 0
    data = table(out)
    rows = {r["name"]: r for r in data["rows"]}
    assert data["inputs"]["test_frames"] == 100 and data["inputs"]["reference_frames"] == [200]
    assert rows["nearest"]["with_true_match"] == 100
    assert data["ground_truth"]["tolerance"] == 2  # the stated default
    # day against day: single-frame HOG finds a third of the re-timed places within ±2 frames,
    # ten times the whole-reference random guess (5/200 per query)
    assert rows["nearest"]["recall@1"] > 0.2 > 0.1 > rows["random"]["recall@1"]


# --------------------------------------------------------------------------- sizes


def test_no_upsampling_of_small_frames_and_size_recorded(tmp_path):
    ref = write_frames(tmp_path / "ref", [4 * k for k in range(M)], seed=1)
    test = write_frames(tmp_path / "test", [4 * k for k in range(M)], gain=0.8, seed=2)
    assert working_size(64, 32) == (64, 32) and working_size(960, 540) == (320, 180)
    out = tmp_path / "a"
    assert run_cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "3", "--out", str(out)]) == 0
    params = json.loads((out / "alignment.json").read_text())["params"]
    assert params["size"] == [64, 32] and params["native_size"] == [64, 32]
    out2 = tmp_path / "b"
    assert run_cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "3", "--size", "128x64",
                    "--out", str(out2)]) == 0  # enlarged only when asked
    assert json.loads((out2 / "alignment.json").read_text())["params"]["size"] == [128, 64]


def test_size_reaches_maxflow_in_compare(tmp_path):
    ref = write_frames(tmp_path / "ref", [4 * k for k in range(M)], seed=1, width=96)
    test = write_frames(tmp_path / "test", [4 * k for k in range(M)], gain=0.8, seed=2, width=96)
    out = tmp_path / "out"
    assert run_cli(["compare", "--test", str(test), "--ref", str(ref), "--size", "48x16", "--k-max", "3",
                    "--methods", "maxflow,nearest", "--out", str(out), "--quiet"]) == 0
    sizes = table(out)["inputs"]["frame_size_per_method"]
    assert sizes == {"maxflow": [48, 16], "maxflow:paper": [48, 16], "nearest": [48, 16]}
    out = tmp_path / "native"
    assert run_cli(["compare", "--test", str(test), "--ref", str(ref), "--k-max", "3", "--methods", "maxflow",
                    "--out", str(out), "--quiet"]) == 0
    assert table(out)["inputs"]["frame_size_per_method"] == {"maxflow": [96, 32], "maxflow:paper": [96, 32]}


# --------------------------------------------------------------------------- features


def first_frames(src: Path, dst: Path, n: int) -> Path:
    """The first ``n`` frames of a real run, as links (nothing copied)."""
    dst.mkdir()
    for j in range(n):
        (dst / f"Image{j:03d}.jpg").symlink_to(src / f"Image{j:03d}.jpg")
    return dst


def test_features_give_the_builtin_descriptors_matches(gardens_point, tmp_path):
    test = first_frames(gardens_point / "day_left", tmp_path / "day_left", 60)
    ref = first_frames(gardens_point / "night_right", tmp_path / "night_right", 60)
    size = working_size(960, 540)
    hog = get_extractor("hog")
    files = []
    for name, folder in (("test", test), ("ref", ref)):
        np.save(tmp_path / f"{name}.npy", hog(load_sequence(folder, size).images))
        files.append(tmp_path / f"{name}.npy")
    a, b = tmp_path / "builtin", tmp_path / "features"
    assert run_cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "5", "--out", str(a)]) == 0
    assert run_cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "5", "--out", str(b),
                    "--features", str(files[0]), "--features", str(files[1])]) == 0
    assert (a / "matches.csv").read_text() == (b / "matches.csv").read_text()
    params = json.loads((b / "alignment.json").read_text())["params"]
    assert params["descriptor"] == "features" and params["features"] == [str(f) for f in files]
    # compare uses them for max-flow and nearest: the same rows as the built-in descriptor
    rows = {}
    for label, extra in (("builtin", []), ("features", ["--features", str(files[0]), "--features", str(files[1])])):
        out = tmp_path / f"cmp_{label}"
        # --descriptor hog: the compare rows use the descriptor the feature files hold
        assert run_cli(["compare", "--test", str(test), "--ref", str(ref), "--k-max", "5", "--methods",
                        "maxflow,nearest", "--descriptor", "hog", "--out", str(out), "--quiet", *extra]) == 0
        rows[label] = [{k: v for k, v in r.items() if k != "seconds"} for r in table(out)["rows"]]
        used = table(out)["inputs"]["frame_size_per_method"]["maxflow"]
        assert used == ("features" if extra else [320, 180])
    assert rows["builtin"] == rows["features"]
    # and they are really used: other descriptors give other matches
    np.save(files[0], np.random.default_rng(0).random((60, 16)).astype(np.float32))
    np.save(files[1], np.random.default_rng(1).random((60, 16)).astype(np.float32))
    c = tmp_path / "random"
    assert run_cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "5", "--out", str(c),
                    "--features", str(files[0]), "--features", str(files[1])]) == 0
    assert (c / "matches.csv").read_text() != (a / "matches.csv").read_text()


def test_features_checked_against_frame_count(tmp_path, capsys):
    ref = write_frames(tmp_path / "ref", [4 * k for k in range(M)], seed=1)
    test = write_frames(tmp_path / "test", [4 * k for k in range(M)], seed=2)
    np.save(tmp_path / "ok.npy", np.ones((M, 8), np.float32))
    np.save(tmp_path / "short.npy", np.ones((M - 1, 8), np.float32))
    np.save(tmp_path / "int.npy", np.ones((M, 8), np.int64))
    for files, message in (
        (["short.npy", "ok.npy"], "has 29 rows but the run has 30 frames"),
        (["int.npy", "ok.npy"], "must be float"),
        (["ok.npy"], "1 file(s) for 2 runs"),
        (["ok.npy", "missing.npy"], "does not exist"),
    ):
        args = [a for f in files for a in ("--features", str(tmp_path / f))]
        with pytest.raises(SystemExit) as e:
            cli(["align", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "o"), *args])
        err = capsys.readouterr().err
        assert e.value.code == 2 and message in err, (files, err)
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------- method specs and truth in align


def test_method_specs_are_generic():
    assert split_method_list("maxflow:eta=0.3,formulation=exact,seqslam,nearest:k_max=2") == [
        "maxflow:eta=0.3,formulation=exact", "seqslam", "nearest:k_max=2"]
    assert parse_method_spec("maxflow:eta=0.3,formulation=exact,couple_references=false") == (
        "maxflow", {"eta": 0.3, "formulation": "exact", "couple_references": False})
    assert parse_method_spec("ablem:descriptor_conf.illumination_invariant=false,k_max=none") == (
        "ablem", {"descriptor_conf": {"illumination_invariant": False}, "k_max": None})
    with pytest.raises(CompareError, match="maxflow has no option 'etta'"):
        parse_method_spec("maxflow:etta=0.3")


def test_compare_method_options_and_flags(tmp_path, capsys):
    ref = write_frames(tmp_path / "ref", [4 * k for k in range(M)], seed=1)
    test = write_frames(tmp_path / "test", [4 * k for k in range(M)], gain=0.8, seed=2)
    out = tmp_path / "out"
    assert run_cli(["compare", "--test", str(test), "--ref", str(ref), "--k-max", "3", "--methods",
                    "maxflow,maxflow:eta=0.3,formulation=exact,nearest", "--descriptor", "seqslam", "--eta", "0.05",
                    "--formulation", "velocity",
                    "--out", str(out), "--quiet"]) == 0
    data = table(out)
    # "maxflow" brings its labelled paper row along (the paper's settings, fixed: --eta leaves it)
    assert [r["name"] for r in data["rows"]] == ["maxflow", "maxflow:paper", "maxflow:eta=0.3,formulation=exact", "nearest"]
    assert data["conf"]["methods"]["maxflow:paper"]["eta"] == 0.01
    assert data["conf"]["methods"]["maxflow:paper"]["descriptor"] == "seqslam"  # the shared descriptor reaches it
    methods = data["conf"]["methods"]
    assert methods["maxflow:eta=0.3,formulation=exact"]["eta"] == 0.3  # its own spec wins over --eta
    assert methods["maxflow"]["eta"] == 0.05
    assert methods["maxflow:eta=0.3,formulation=exact"]["formulation"] == "exact"
    assert methods["maxflow"]["descriptor"] == methods["nearest"]["descriptor"] == "seqslam"
    for args, message in ((["--methods", "maxflow:etta=1"], "no option 'etta'"), (["--eta", "-1"], "--eta")):
        with pytest.raises(SystemExit) as e:
            cli(["compare", "--test", str(test), "--ref", str(ref), "--out", str(tmp_path / "bad"), *args])
        assert e.value.code == 2 and message in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_align_with_truth_scores_and_readable_scores(tmp_path, capsys):
    ref = write_frames(tmp_path / "ref", [4 * k for k in range(M)], seed=1)
    test = write_frames(tmp_path / "test", [8 * k for k in range(M // 2)], gain=0.8, seed=2)
    truth = tmp_path / "truth.csv"
    truth.write_text("test_frame,ref_frame\n" + "".join(f"{k},{2 * k}\n" for k in range(M // 2)))
    out = tmp_path / "out"
    # the paper's formulation prints raw costs (the default's are normalised z-scores)
    assert run_cli(["align", "--formulation", "velocity", "--test", str(test), "--ref", str(ref), "--k-max", "15", "--descriptor", "seqslam",
                    "--formulation", "paper", "--truth", str(truth), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    record = json.loads((out / "alignment.json").read_text())
    assert record["scores"]["queries"] == M // 2 and record["scores"]["ground_truth"]["kind"] == "sets"
    assert f"AUC {record['scores']['auc']:.3f}" in printed
    assert (out / "pr.png").is_file() and "correct" in (out / "matches.csv").read_text().splitlines()[0]
    # seqslam's costs are ~1e-4: printed with significant digits, not as 0.0000
    assert "median 0.0000" not in printed and "score (1 - cos) median" in printed
    # printed time = wall time with its parts (startup and outputs included)
    line = next(ln for ln in printed.splitlines() if ln.startswith("time "))
    assert "wall" in line and "startup" in line and "outputs" in line


def test_compare_help_states_the_tolerance_defaults(capsys):
    with pytest.raises(SystemExit):
        cli(["compare", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "frames (default 2," in text and "(default 5)" in text and "never enlarged" in text
