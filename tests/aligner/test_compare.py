"""`placematch compare` end to end on small synthetic folders, and its input errors."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.ndimage import gaussian_filter

from aligner.baselines import run_baseline
from aligner.candidates import check_ranking
from aligner.compare import (METHODS, CompareError, _resolve_k, base_method, check_conf, confs, format_table, main,
                             select_methods, table_columns)
from aligner.matches import Matches
from aligner.metrics import GroundTruth, paper_precision_at_full_recall, summary
from placeenv.cli import main as cli
from placematch_io import MANIFEST

M = 36  # frames per sequence


def panorama(seed: int = 0) -> np.ndarray:
    """A long smooth RGB texture; a frame is a window sliding along it (a camera moving)."""
    rng = np.random.default_rng(seed)
    pano = gaussian_filter(rng.random((48, 72 + 8 * M, 3)), sigma=(2, 2, 0))
    pano = (pano - pano.min()) / (pano.max() - pano.min())
    return pano


def write_run(folder: Path, gain: float, noise: float, seed: int, shift: int = 0, n: int = M) -> Path:
    pano = panorama()
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    for j in range(n):
        x = 8 * j + shift + 2  # +2: room for shift = -1
        im = pano[:, x : x + 64] * gain + noise * rng.standard_normal((48, 64, 3))
        im = np.clip(im * 255, 0, 255).astype(np.uint8)
        cv2.imwrite(str(folder / f"{j:06d}.png"), im[..., ::-1])
    return folder


@pytest.fixture(scope="module")
def folders(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("seqs")
    return {
        "test": write_run(root / "test", 1.0, 0.08, 1),
        "bright": write_run(root / "bright", 0.9, 0.03, 2, shift=1),
        "dim": write_run(root / "dim", 0.6, 0.05, 3, shift=-1),
    }


def write_dataset(root: Path, s_offset: float = 0.0) -> Path:
    runs = {"run_test": (1.0, 0.08, 1, 0.0), "run_ref": (0.9, 0.03, 2, s_offset)}
    for name, (gain, noise, seed, off) in runs.items():
        write_run(root / name / "frames", gain, noise, seed)
        with open(root / name / "poses.csv", "w") as f:
            f.write("frame,t,s,x,y,z,yaw,lateral_offset\n")
            for j in range(M):
                s = 2.0 * j + off
                f.write(f"{j},{j / 10:.6f},{s:.6f},{s:.6f},0.000000,1.500000,0.000000,0.000000\n")
        (root / name / "run.json").write_text(json.dumps({"name": name, "num_frames": M, "complete": True}))
    (root / "dataset.json").write_text(json.dumps({"runs": list(runs), "test": "run_test", "seed": 0}))
    return root


def test_cli_writes_table_json_and_figure(folders, tmp_path, capsys):
    out = tmp_path / "out"
    rc = cli(["compare", "--test", str(folders["test"]), "--ref", str(folders["bright"]), "--ref",
              str(folders["dim"]), "--k-max", "3", "--tolerance", "1", "--out", str(out), "--quiet"])
    assert rc == 0
    printed = capsys.readouterr().out
    table = (out / "table.md").read_text()
    assert table in printed
    data = json.loads((out / "table.json").read_text())
    names = [r["name"] for r in data["rows"]]
    assert names == ["maxflow", "maxflow:paper", "seqslam", "seqslam[bright]", "seqslam[dim]", "ablem",
                     "ablem[bright]", "ablem[dim]", "nearest", "dag", "random", "diagonal"]
    for r in data["rows"]:
        assert f"| {r['name']} |" in table
        assert 0.0 <= r["auc"] <= 1.0 and 0.0 <= r["recall@1"] <= 1.0 and r["seconds"] >= 0
        assert r["window"] == ("k=0" if r["name"] == "diagonal" else "±3")
    assert data["ground_truth"] == {"kind": "frames", "tolerance": 1.0, "unit": "frames"}
    assert data["seed"] == 0 and data["conf"]["k_max"] == 3
    assert (out / "pr.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST, "pr.png", "table.json", "table.md"]  # no temp files left
    # the easy synthetic route: the sequence methods must beat the random floor of the window
    rows = {r["name"]: r for r in data["rows"]}
    assert rows["maxflow"]["auc"] > rows["random"]["auc"]
    assert rows["seqslam[bright]"]["auc"] > rows["random"]["auc"]


def test_same_seed_same_rows(folders):
    conf = select_methods(confs["same-window"], ["seqslam", "nearest", "random"])
    conf["k_max"] = 3
    _, a = main(conf, folders["test"], [folders["bright"]], tolerance=1, progress=False)
    _, b = main(conf, folders["test"], [folders["bright"]], tolerance=1, progress=False)
    strip = lambda rows: [{k: v for k, v in r.items() if k != "seconds"} for r in rows]  # noqa: E731
    assert strip(a) == strip(b)
    conf["seed"] = 5
    _, c = main(conf, folders["test"], [folders["bright"]], tolerance=1, progress=False)
    assert strip(c)[:-1] == strip(a)[:-1]  # only the random floor depends on the seed
    assert strip(c)[-1] != strip(a)[-1]


def test_wide_conf_searches_whole_references(folders):
    # every method at ±100 (here: the whole 36 frames too); the whole-reference rows labelled
    conf = select_methods(confs["wide"], ["nearest:whole", "random:whole"])
    comp, rows = main(conf, folders["test"], [folders["bright"]], tolerance=1, progress=False)
    assert [(r["name"], r["window"]) for r in rows] == [("nearest:whole", "whole"), ("random:whole", "whole")]
    # the whole-reference random guess is right ~3/36 of the time, far below the window's 3/7
    assert rows[1]["recall@1"] < 0.3


def test_dataset_gives_metric_truth(tmp_path):
    root = write_dataset(tmp_path / "ds")
    out = tmp_path / "out"
    rc = cli(["compare", "--dataset", str(root), "--methods", "nearest,random", "--k-max", "2",
              "--tolerance-m", "2.5", "--out", str(out), "--quiet"])
    assert rc == 0
    data = json.loads((out / "table.json").read_text())
    assert data["ground_truth"] == {"kind": "metric", "tolerance": 2.5, "unit": "m"}
    assert data["references"] == ["run_ref"]
    assert "mean_error_m" in data["rows"][0] and "pct_beyond_7m" in data["rows"][0]


def test_bad_input_exits_2_with_a_named_error(folders, tmp_path, capsys):
    short = write_run(tmp_path / "data" / "short", 1.0, 0.0, 4, n=M - 5)  # --out (tmp_path / "o") outside it
    cases = [
        (["--test", str(folders["test"]), "--ref", str(short)], f"--ref {short} has {M - 5} frames"),
        (["--test", str(folders["test"]), "--ref", str(folders["bright"]), "--methods", "maxflow,seqslim"],
         "unknown method(s) ['seqslim']"),
        (["--test", str(folders["test"])], "at least one --ref"),
        (["--test", str(tmp_path / "nowhere"), "--ref", str(folders["bright"])], "does not exist"),
        (["--dataset", str(short.parent)], "has no dataset.json"),
        (["--dataset", str(write_dataset(tmp_path / "far", s_offset=500.0)), "--methods", "nearest"],
         "ground truth is empty"),
    ]
    for args, message in cases:
        with pytest.raises(SystemExit) as e:
            cli(["compare", *args, "--out", str(tmp_path / "o"), "--quiet"])
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert "placematch compare: error:" in err and message in err, (args, err)
    assert not (tmp_path / "o").exists()  # nothing written for bad input


def test_conf_validation():
    with pytest.raises(CompareError, match="unknown method"):
        check_conf({"methods": {"maxflow": {}, "seqslim": {}}})
    with pytest.raises(CompareError, match="unknown configuration key"):
        check_conf({"kmax": 3})
    with pytest.raises(CompareError, match="k_max"):
        check_conf({"k_max": -2})
    with pytest.raises(ValueError, match="ground truth is for 5 test frames"):
        main(select_methods(confs["same-window"], ["random"]), np.zeros((4, 8, 8), np.uint8),
             [np.zeros((4, 8, 8), np.uint8)], gt=GroundTruth.identity(5, 1, 1), progress=False)


def test_method_variants_run_under_their_own_label(folders):
    conf = check_conf({"k_max": 3, "methods": {"nearest": {}, "nearest:whole": {"k_max": None}}, "per_reference": []})
    _, rows = main(conf, folders["test"], [folders["bright"]], tolerance=1, progress=False)
    assert [(r["name"], r["method"], r["window"]) for r in rows] == [
        ("nearest", "nearest", "±3"), ("nearest:whole", "nearest:whole", "whole")]
    with pytest.raises(CompareError, match="unknown method"):
        check_conf({"methods": {"nearst:x": {}}})


# -- issue 10, a fair comparison: equal search ranges, the floors, the informative metrics --------


def _windows(conf: dict) -> dict[str, int | None]:
    return {key: _resolve_k(m.get("k_max", "same"), conf["k_max"], key) for key, m in conf["methods"].items()}


@pytest.mark.parametrize("name", sorted(confs))
def test_every_named_conf_gives_every_method_the_same_window(name):
    conf = confs[name]
    for key, k in _windows(conf).items():
        if key == "diagonal":
            assert k == 0  # frame j only: inside every window
        elif ":" not in key:
            assert k == conf["k_max"], (name, key, k)
        else:  # a labelled row: the same range, or another range only as an explicit ":whole" row
            assert k == conf["k_max"] or (key.endswith(":whole") and k is None), (name, key, k)


def test_demo_gives_every_method_the_same_window():
    from placeenv.demo import _compare_conf

    conf = _compare_conf(15, 0.3, "paper")
    for key, k in _windows(conf).items():
        if key != "diagonal" and not key.endswith(":whole"):
            assert k == 15, (key, k)


def test_compare_runs_every_method_in_one_window_by_default(folders, tmp_path):
    out = tmp_path / "out"
    assert cli(["compare", "--test", str(folders["test"]), "--ref", str(folders["bright"]), "--k-max", "2",
                "--tolerance", "1", "--out", str(out), "--quiet"]) == 0
    rows = json.loads((out / "table.json").read_text())["rows"]
    assert {r["window"] for r in rows if r["name"] != "diagonal"} == {"±2"}
    # the paper conf: the same, plus the published whole-reference runs, labelled
    _, paper = main(select_methods(confs["paper"], ["seqslam", "ablem", "nearest"]), folders["test"],
                    [folders["bright"]], tolerance=1, progress=False)
    assert [(r["name"], r["window"]) for r in paper] == [
        ("seqslam", "±5"), ("seqslam:whole", "whole"), ("ablem", "±5"), ("ablem:whole", "whole"),
        ("nearest", "±5")]


def test_diagonal_scores_one_on_a_synchronised_generated_pair(tmp_path):
    # a generated dataset whose test and reference runs share one speed profile (frame j = frame j)
    root = write_dataset(tmp_path / "ds")
    out = tmp_path / "out"
    assert cli(["compare", "--dataset", str(root), "--methods", "diagonal,random", "--k-max", "5",
                "--tolerance-m", "1.0", "--out", str(out), "--quiet"]) == 0
    rows = {r["name"]: r for r in json.loads((out / "table.json").read_text())["rows"]}
    d = rows["diagonal"]
    assert d["auc"] == 1.0 and d["recall@1"] == 1.0 and d["p_at_100r_paper"] == 1.0 and d["r_at_100p"] == 1.0
    assert rows["random"]["recall@1"] < 0.5  # 2 m per frame, 1 m tolerance: 1 in 11 candidates right
    assert "| diagonal | k=0 |" in (out / "table.md").read_text()
    # the guess, then the frames nearest the diagonal; random: its +-5 window's four places, then the rest
    assert d["candidates"] == 10 and rows["random"]["candidates"] == 10
    assert "not shown" not in (out / "table.md").read_text()
    # desynchronised (the reference started 6 m later): the diagonal is only as good as the drift allows
    shifted = run_baseline("diagonal", 36, [36])
    gt = GroundTruth.from_arclength(2.0 * np.arange(36), [2.0 * np.arange(36) + 6.0], 1.0)
    assert summary(shifted, gt)["recall@1"] == 0.0


def test_paper_p_at_100r_equals_recall_at_1_when_every_query_is_accepted(folders):
    conf = select_methods(confs["same-window"], ["maxflow", "nearest", "random", "diagonal"])
    _, rows = main(conf, folders["test"], [folders["bright"], folders["dim"]], tolerance=1, progress=False)
    for r in rows:  # every method matches every query here, and every query has a true match
        assert r["with_true_match"] == r["queries"]
        assert r["p_at_100r_paper"] == pytest.approx(r["recall@1"])
    table = format_table(rows)
    head = [h.strip() for h in table.splitlines()[0].strip("|").split("|")]
    col = head.index("P@100R (paper)")
    for line, r in zip(table.splitlines()[2:], rows):
        assert line.strip("|").split("|")[col].strip() == f"{r['recall@1']:.3f}"
    # a query left unmatched is not accepted: the paper's P@100R is over the matched queries
    m = Matches("x", np.array([0, 0, -1]), np.array([0, 5, -1]), np.array([0.1, 0.2, np.inf]),
                np.array([[0, 5, -1]]), np.array([[0.1, 0.2, np.inf]]))
    gt = GroundTruth.identity(3, 1, 0)
    assert paper_precision_at_full_recall(m, gt) == 0.5 and summary(m, gt)["recall@1"] == pytest.approx(1 / 3)


def test_tables_hide_constant_columns_and_incomparable_recall_at_k():
    rows = [
        {"name": "maxflow", "window": "±5", "auc": 0.8, "p_at_100r": 0.0, "p_at_100r_paper": 0.9,
         "r_at_100p": 0.2, "recall@1": 0.9, "recall@5": 0.9, "recall@10": 0.9, "candidates": 2, "seconds": 1.0},
        {"name": "seqslam", "window": "±5", "auc": 0.7, "p_at_100r": 0.0, "p_at_100r_paper": 0.85,
         "r_at_100p": 0.1, "recall@1": 0.85, "recall@5": 0.97, "recall@10": 0.99, "candidates": 10, "seconds": 0.5},
    ]
    cols, notes = table_columns(rows)
    keys = [k for k, _ in cols]
    assert keys == ["name", "p_at_100r_paper", "auc", "r_at_100p", "recall@1", "seconds"]
    text = format_table(rows)
    assert "Same for every row: window ±5, P@100R (VPR_Tutorial) 0.000." in text
    assert "R@5, R@10 not shown" in text and "| R@5 |" not in text
    # when every method offers 10 candidates, R@5 and R@10 are comparable and shown
    wide = [{**r, "candidates": 10} for r in rows]
    assert "recall@5" in [k for k, _ in table_columns(wide)[0]]
    # a single row hides nothing but the incomparable
    assert "window" in [k for k, _ in table_columns(rows[:1])[0]]


def test_gardens_point_claims_are_checked_in_the_same_window_too():
    import importlib.util

    from aligner.compare import Inputs, run_methods
    from aligner.sequences import ImageSequence

    path = Path(__file__).resolve().parents[2] / "scripts" / "reproduce_gardens_point.py"
    spec = importlib.util.spec_from_file_location("reproduce_gardens_point", path)
    gp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gp)
    rng = np.random.default_rng(0)
    frames = lambda: (rng.random((16, 24, 32, 3)) * 255).astype(np.uint8)  # noqa: E731
    grey = lambda c: ImageSequence(c.mean(axis=3).astype(np.uint8))  # noqa: E731
    gp.SETTINGS = ("paper",)  # one setting keeps the test fast; the claims code is the same for each
    results = {}
    for label, _, refs in gp.ROTATIONS:
        cols = [frames() for _ in range(3)]
        conf = gp.setting_conf("paper", 0, (32, 24))
        # the claims read max-flow (best over references) and every rival: skip max-flow's extra runs
        conf["methods"] = {k: v for k, v in conf["methods"].items() if not k.startswith("maxflow:")}
        conf["per_reference"] = [m for m in conf["per_reference"] if m != "maxflow"]
        conf["k_max"] = 3
        inputs = Inputs(grey(cols[0]), [grey(c) for c in cols[1:]], cols[0], cols[1:], list(refs))
        results[("paper", label)] = (run_methods(conf, inputs, progress=False), GroundTruth.identity(16, 2, 1))
    claims = gp.check_claims(results, 1)
    assert {c["rival_window"] for c in claims} == {"same", "whole", "k=0"}
    rivals = {c["rival"] for c in claims}
    assert {"seqslam", "seqslam:whole", "ablem", "ablem:whole", "seqslam[day_left]", "seqslam:whole[day_left]",
            "diagonal"} <= rivals
    # the floor on synchronised data: the diagonal is right everywhere, max-flow cannot beat it
    assert not any(c["holds"] for c in claims if c["rival"] == "diagonal")


def test_compare_searches_the_whole_reference_by_default(folders, tmp_path):
    # VPR-Bench's retrieval setting: a window around the diagonal would give synchronised data away
    out = tmp_path / "out"
    assert cli(["compare", "--test", str(folders["test"]), "--ref", str(folders["bright"]), "--methods",
                "nearest,random,diagonal", "--tolerance", "1", "--out", str(out), "--quiet"]) == 0
    data = json.loads((out / "table.json").read_text())
    assert data["conf"]["k_max"] is None
    assert {r["name"]: r["window"] for r in data["rows"]} == {"nearest": "whole", "random": "whole", "diagonal": "k=0"}
    rows = {r["name"]: r for r in data["rows"]}
    assert rows["random"]["recall@1"] < 0.3  # 3 of 36 frames right, not the window's 3 of 7
    # the window is still there, by name and labelled
    out2 = tmp_path / "out2"
    assert cli(["compare", "--test", str(folders["test"]), "--ref", str(folders["bright"]), "--methods", "nearest",
                "--conf", "same-window", "--tolerance", "1", "--out", str(out2), "--quiet"]) == 0
    assert [r["window"] for r in json.loads((out2 / "table.json").read_text())["rows"]] == ["±5"]


def test_compare_warns_when_the_truth_lies_outside_the_window(tmp_path, capsys):
    # the reference starts 40 m (20 frames) later: within ±5 frames of the diagonal only the
    # last frames' truth is reachable, which a table of zeros would not say
    root = write_dataset(tmp_path / "ds", s_offset=40.0)
    out = tmp_path / "out"
    assert cli(["compare", "--dataset", str(root), "--methods", "nearest,random,diagonal", "--conf", "same-window",
                "--tolerance-m", "1", "--out", str(out), "--quiet"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(err) == 1, err
    # only test frames 20..35 (s 40..70 m) have a true match, reference frames 0..15: 20 frames off
    data = json.loads((out / "table.json").read_text())
    n_pos = data["rows"][0]["with_true_match"]
    assert f"{n_pos} of {n_pos} test frames have no true match within ±5 frames" in err[0]
    assert "so nearest, random cannot match them (at most R@1 0.000)" in err[0] and "--conf whole" in err[0]
    assert data["inputs"]["window_warnings"] == err
    # over the whole reference there is nothing to warn about
    assert cli(["compare", "--dataset", str(root), "--methods", "nearest", "--tolerance-m", "1",
                "--out", str(tmp_path / "o2"), "--quiet"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_table_names_both_p_at_100r_and_defines_every_metric_shown():
    rows = [{"name": "a", "window": "whole", "auc": 0.5, "p_at_100r": 0.0, "p_at_100r_paper": 0.9, "r_at_100p": 0.1,
             "recall@1": 0.9, "candidates": 1},
            {"name": "b", "window": "whole", "auc": 0.4, "p_at_100r": 0.1, "p_at_100r_paper": 0.8, "r_at_100p": 0.2,
             "recall@1": 0.8, "candidates": 1}]
    text = format_table(rows)
    head = [h.strip() for h in text.splitlines()[0].strip("|").split("|")]
    assert "P@100R (paper)" in head and "P@100R (VPR_Tutorial)" in head and "P@100R" not in head
    foot = text.split("Definitions:", 1)[1]
    for name in ("P@100R (paper):", "P@100R (VPR_Tutorial):", "AUC:", "R@100P:", "R@K:"):
        assert f"- {name}" in foot, name
    assert "equals R@1" in foot


def test_a_library_warning_names_the_method_that_raised_it(folders, monkeypatch, capsys):
    # numpy's "All-NaN slice encountered" came out of the DAG's hidden cost with no method named
    import warnings

    from aligner import compare as compare_module

    real = compare_module._run_baseline

    def noisy(name, *a, **k):
        if name == "nearest":
            warnings.warn("All-NaN slice encountered", RuntimeWarning)
            warnings.warn("All-NaN slice encountered", RuntimeWarning)
        return real(name, *a, **k)

    monkeypatch.setattr(compare_module, "_run_baseline", noisy)
    main(select_methods(confs["whole"], ["nearest", "random"]), folders["test"], [folders["bright"]], tolerance=1,
         progress=False)
    err = capsys.readouterr().err.splitlines()
    assert err == ["compare: nearest: RuntimeWarning: All-NaN slice encountered"]  # once, named, random silent


LONG = 80  # frames: room for ten places 3 frames apart after SeqSLAM's unscored ends


@pytest.fixture(scope="module")
def long_folders(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("long")
    rng = np.random.default_rng(7)
    pano = gaussian_filter(rng.random((48, 80 + 8 * LONG, 3)), sigma=(2, 2, 0))
    pano = (pano - pano.min()) / (pano.max() - pano.min())
    out = {}
    for name, gain, noise, seed, shift in (("test", 1.0, 0.08, 1, 0), ("bright", 0.9, 0.03, 2, 1), ("dim", 0.6, 0.05, 3, -1)):
        folder = root / name
        folder.mkdir()
        noise_rng = np.random.default_rng(seed)
        for j in range(LONG):
            x = 8 * j + shift + 2
            im = pano[:, x : x + 64] * gain + noise * noise_rng.standard_normal((48, 64, 3))
            cv2.imwrite(str(folder / f"{j:06d}.png"), np.clip(im * 255, 0, 255).astype(np.uint8)[..., ::-1])
        out[name] = folder
    return out


def test_every_method_offers_ten_candidates_and_compare_shows_recall_at_5_and_10(long_folders):
    # the default conf (whole references), every method, two references
    f = long_folders
    comp, rows = main(confs["whole"], f["test"], [f["bright"], f["dim"]], tolerance=1, progress=False)
    table = format_table(rows)
    assert "| R@1 | R@5 | R@10 |" in table.splitlines()[0] and "not shown" not in table
    gt = GroundTruth.identity(LONG, 2, 1)
    assert {base_method(r.method) for r in comp.runs} == set(METHODS)
    for run, row in zip(comp.runs, rows):
        mt = run.matches
        assert row["candidates"] >= 10, run.name
        assert mt.ranked_ref.shape[1] >= 10 and (mt.ranked_ref[:, 1:] >= 0).all(), run.name
        check_ranking(mt.ranked_ref, mt.ranked_frame)
        # the first candidate is the best match, bit for bit, so R@1 is what it was without a ranking
        ok = mt.best_ref >= 0
        np.testing.assert_array_equal(mt.ranked_ref[:, 0], np.where(ok, mt.best_ref, -1), err_msg=run.name)
        np.testing.assert_array_equal(mt.ranked_frame[:, 0][ok], mt.best_frame[ok], err_msg=run.name)
        alone = Matches(mt.method, mt.best_ref, mt.best_frame, mt.score, mt.local_frame, mt.local_cost)
        g = gt if len(run.references) == 2 else gt.subset(run.references)
        assert summary(alone, g)["recall@1"] == row["recall@1"], run.name
        assert row["recall@1"] <= row["recall@5"] <= row["recall@10"], run.name
    # on this easy route the ranking finds what the best match misses somewhere
    assert any(r["recall@10"] > r["recall@1"] for r in rows)
