"""The experiments' machinery: ground-truth facts, the paper's metrics, features, scripts and CLI."""
from __future__ import annotations

import copy
import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from aligner.costs import OUTSIDE_COST
from aligner.matches import Matches
from aligner.metrics import GroundTruth
from placeenv import experiments as ex

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))

#: script -> the experiment module it fronts
EXPERIMENT_OF = {script: module for module, script in ex.EXPERIMENTS.values()}


def script(name: str):
    """The experiment module behind ``scripts/<name>.py`` (report.py is a script of its own)."""
    return importlib.import_module(EXPERIMENT_OF.get(name, name))


def matches(ref, frame, score) -> Matches:
    ref, frame = np.asarray(ref), np.asarray(frame)
    return Matches("t", ref, frame, np.asarray(score, float), frame[None, :], np.asarray(score, float)[None, :])


# --------------------------------------------------------------------------- ground truth


def test_required_shift_covering_and_coverage_by_hand():
    # test frames at s = 0, 10, 20, 30; the reference stops at s = 10 for three frames
    test_s = np.array([0.0, 10.0, 20.0, 30.0])
    ref_s = np.array([0.0, 10.0, 10.0, 10.0, 20.0, 30.0])
    gt = GroundTruth.from_arclength(test_s, [ref_s], tolerance_m=1.0)
    # correct frames: j=0 -> {0}; j=1 -> {1,2,3}; j=2 -> {4}; j=3 -> {5}
    assert ex.required_shift(gt).tolist() == [[0, 0, 2, 2]]
    assert ex.covering_k_max(gt) == 2
    assert ex.true_drift(gt) == 2
    assert ex.window_coverage(gt, 0) == 0.5
    assert ex.window_coverage(gt, 1) == 0.5
    assert ex.window_coverage(gt, 2) == 1.0


def test_covering_needs_every_reference_coverage_any():
    test_s = np.arange(4) * 10.0
    in_sync = np.arange(4) * 10.0
    late = np.r_[0.0, 0.0, 0.0, np.arange(4) * 10.0]  # three frames late
    gt = GroundTruth.from_arclength(test_s, [in_sync, late], tolerance_m=1.0)
    assert ex.window_coverage(gt, 0) == 1.0  # the synchronised reference always has one
    assert ex.covering_k_max(gt) == 3  # but the late one needs the window of 3


def test_paper_precision_at_full_recall_and_curve_by_hand():
    gt = GroundTruth.from_frames(np.arange(5), tolerance=0)
    # queries 0, 1, 3 right; 2 wrong; 4 unmatched (never accepted)
    m = matches([0, 0, 0, 0, -1], [0, 1, 4, 3, -1], [0.1, 0.2, 0.3, 0.4, np.inf])
    assert ex.paper_precision_at_full_recall(m, gt) == pytest.approx(3 / 4)
    p, r = ex.paper_pr_curve(m, gt)
    # thresholds 0.1..0.4: TP 1,2,2,3 of 1,2,3,4 accepted; FN = 4,3,2,1 rejected positives
    assert p.tolist() == pytest.approx([1.0, 1.0, 1.0, 2 / 3, 3 / 4])
    assert r.tolist() == pytest.approx([0.0, 1 / 5, 2 / 5, 2 / 4, 3 / 4])
    # VPR_Tutorial's P@100R is 0 here (query 2 is wrong); the paper's is not
    row = ex.evaluate(m, gt)
    assert row["p100r"] == 0.0 and row["p100r_paper"] == pytest.approx(0.75)


def test_paper_p100r_equals_aligner_metrics_and_its_definition_on_random_matches():
    # the experiments' P@100R is aligner.metrics' one: the same number on random matches,
    # unmatched queries (ref -1, infinite score) included, and both equal the count by hand
    from aligner import metrics

    rng = np.random.default_rng(7)
    for trial in range(200):
        n, m, tol = int(rng.integers(1, 4)), int(rng.integers(1, 30)), int(rng.integers(0, 3))
        truth = rng.integers(0, 40, (n, m))
        truth[:, 0] = rng.integers(0, 40, n)  # at least one query with a true match
        truth[1:][rng.random((n - 1, m)) < 0.2] = -1
        gt = GroundTruth.from_frames(truth, tolerance=tol)
        ref = rng.integers(0, n, m)
        frame = np.where(rng.random(m) < 0.5, truth[ref, np.arange(m)] + rng.integers(-3, 4, m), rng.integers(0, 40, m))
        score = rng.random(m)
        gone = rng.random(m) < 0.15
        ref, frame, score = np.where(gone, -1, ref), np.where(gone, -1, np.maximum(frame, 0)), np.where(gone, np.inf, score)
        mt = Matches("t", ref, frame, score, np.tile(np.maximum(frame, 0), (n, 1)), np.tile(score, (n, 1)))
        accepted = [j for j in range(m) if ref[j] >= 0 and np.isfinite(score[j])]
        right = sum(truth[ref[j], j] >= 0 and abs(frame[j] - truth[ref[j], j]) <= tol for j in accepted)
        by_hand = right / len(accepted) if accepted else 0.0
        assert ex.paper_precision_at_full_recall(mt, gt) == pytest.approx(by_hand, abs=1e-15), trial
        assert metrics.paper_precision_at_full_recall(mt, gt) == ex.paper_precision_at_full_recall(mt, gt), trial


def test_paper_p100r_is_one_when_every_query_is_right():
    gt = GroundTruth.from_frames(np.arange(3), tolerance=0)
    m = matches([0, 0, 0], [0, 1, 2], [0.3, 0.1, 0.2])
    assert ex.paper_precision_at_full_recall(m, gt) == 1.0
    assert ex.paper_auc(m, gt) == pytest.approx(1.0)


# --------------------------------------------------------------------------- features and noise


def test_bits_feature_cosine_is_monotone_in_hamming():
    rng = np.random.default_rng(0)
    packed = rng.integers(0, 256, (6, 32), dtype=np.uint8)
    x = ex.features._transform(packed, "bits")
    assert x.shape == (6, 256) and set(np.unique(x)) == {-1.0, 1.0}
    bits = np.unpackbits(packed, axis=1)
    ham = (bits[:, None, :] != bits[None, :, :]).sum(-1)
    cos = (x @ x.T) / 256
    assert np.allclose(cos, 1 - 2 * ham / 256)


def test_feature_spec_errors_name_the_input():
    with pytest.raises(ex.ExperimentError, match="nope"):
        ex.feature_spec("nope")
    with pytest.raises(ex.ExperimentError, match="binary"):
        ex.feature_spec("hog+bits")
    with pytest.raises(ex.ExperimentError, match="transform"):
        ex.feature_spec("hog+rot13")
    assert not ex.is_float_feature(ex.feature_spec("able"))
    assert ex.is_float_feature(ex.feature_spec("able+bits"))


def test_features_are_cached(setups, monkeypatch):
    from aligner.descriptors.thumbnail import SeqSLAMThumbnail

    run = ex.load_dataset(setups["desync"].root)["noon"]
    calls = []
    real = SeqSLAMThumbnail._extract
    monkeypatch.setattr(SeqSLAMThumbnail, "_extract", lambda self, ims: calls.append(len(ims)) or real(self, ims))
    first = ex.run_features(run, "seqslam+centre")
    assert sum(calls) == len(run)
    again = ex.run_features(run, "seqslam+centre")
    assert sum(calls) == len(run) and np.array_equal(first, again)  # the second call extracted nothing
    assert abs(float(first.mean())) < 5  # the 127 offset is gone


def test_noisy_costs_seeded_and_outside_untouched():
    c = np.full((1, 4, 3), 0.5)
    c[0, 0, 0] = OUTSIDE_COST
    a, b = ex.noisy_costs(c, 0.1, 7), ex.noisy_costs(c, 0.1, 7)
    assert np.array_equal(a, b) and not np.array_equal(a, ex.noisy_costs(c, 0.1, 8))
    assert a[0, 0, 0] == OUTSIDE_COST and (a >= 0).all()
    with pytest.raises(ex.ExperimentError, match="sigma"):
        ex.noisy_costs(c, -1.0, 0)


def test_check_scenario_errors_before_rendering():
    with pytest.raises(ex.ExperimentError, match="no-such-preset"):
        ex.check_scenario({"preset": "no-such-preset"})
    with pytest.raises(ex.ExperimentError, match="colour"):
        ex.check_scenario({"preset": "demo", "colour": 1})
    with pytest.raises(ex.ExperimentError, match="seed"):
        ex.check_scenario({"preset": "demo", "seed": "zero"})


# --------------------------------------------------------------------------- scripts


def dataset_entry(setups, name: str) -> dict:
    s = setups[name]
    return {"dataset": str(s.root), "tolerance_m": s.gt.tolerance}


def test_kmax_script_writes_outputs_and_repeats_byte_for_byte(setups, tmp_path):
    kmax = script("ablate_kmax")
    conf = copy.deepcopy(kmax.confs["quick"])
    conf["scenarios"] = {"desync": dataset_entry(setups, "desync"), "sync": dataset_entry(setups, "sync")}
    conf["k_max"] = [1, 10, 40]
    conf["pr_k_max"] = [1, 40]
    rows = kmax.main(conf, tmp_path / "a", workers=1, progress=False)
    kmax.main(copy.deepcopy(conf), tmp_path / "b", workers=2, progress=False)
    # scenarios x (maxflow, nearest, maxflow-independent) x (k_max + each scenario's covering k_max + 2)
    assert len(rows) == 2 * 3 * 4
    covering = {n: ex.covering_k_max(setups[n].gt) + 2 for n in ("desync", "sync")}
    for n in covering:
        assert sorted({r["k_max"] for r in rows if r["scenario"] == n}) == sorted({1, 10, 40, covering[n]})
    for f in ("kmax.csv", "kmax.md", "table1.md"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes(), f
    for f in ("kmax.png", "kmax_pr.png"):
        assert 0 < (tmp_path / "a" / f).stat().st_size < 200_000
    # no temporary files left; the per-task result cache stays (a resume reads it), whole files only
    assert [p.name for p in (tmp_path / "a").glob(".*")] == [".task-cache"]
    cached = list((tmp_path / "a" / ".task-cache").rglob("*.pkl"))
    assert len(cached) == len(rows) and not list((tmp_path / "a" / ".task-cache").rglob(".*"))


def test_eta_script_energy_gap_never_negative(setups, tmp_path):
    eta = script("ablate_eta")
    conf = copy.deepcopy(eta.confs["quick"])
    conf["scenarios"] = {"desync": dataset_entry(setups, "desync")}
    conf["eta"], conf["noise"] = [0.0, 0.01, 1.0], [0.0, 1.0]
    rows = eta.main(conf, tmp_path, workers=1, progress=False)
    assert len(rows) == 3 * (1 + 3) * 2  # etas x (one clean + three noisy draws) x formulations
    assert all(r["energy_gap"] >= -1e-9 for r in rows)
    assert all(r["energy_gap"] == 0 and r["labels_differ"] == 0 for r in rows if r["formulation"] == "exact")
    # at eta = 0 the two graphs are the same graph
    assert all(r["labels_differ"] == 0 for r in rows if r["eta"] == 0)
    assert (tmp_path / "eta.png").stat().st_size < 200_000


def test_references_script_runs_every_subset(setups, tmp_path):
    refs = script("ablate_references")
    conf = copy.deepcopy(refs.confs["quick"])
    conf["scenarios"] = {"sync": dataset_entry(setups, "sync")}
    rows = refs.main(conf, tmp_path, workers=1, progress=False)
    assert len(rows) == 7 + 5  # 3 references: 3 + 3 + 1 subsets, and the 5 other orders of all 3
    assert sum(r["order"] for r in rows) == 3
    perms = [r for r in rows if r["permutation"]]
    assert len(perms) == 5 and all(r["n"] == 3 and r["p100r_independent"] is None for r in perms)
    assert len({r["references"] for r in perms}) == 5
    full = json.loads((tmp_path / "references.json").read_text())["summary"][-1]
    assert full["orders"] == 6 and full["subsets"] == 1
    every = [r["p100r_paper"] for r in rows if r["n"] == 3]
    assert full["p100r_orders_min"] == min(every) and full["p100r_orders_max"] == max(every)
    assert (tmp_path / "references.png").stat().st_size < 200_000


def test_descriptors_script(setups, tmp_path):
    desc = script("ablate_descriptors")
    conf = copy.deepcopy(desc.confs["quick"])
    conf["scenarios"] = {"sync": dataset_entry(setups, "sync")}
    conf["timing_frames"] = 4
    rows = desc.main(conf, tmp_path, workers=1, progress=False)
    features = {r["feature"] for r in rows if r["method"] == "maxflow"}
    assert features == {"hog", "seqslam+centre", "able+bits"}
    assert {r["method"] for r in rows} == {"maxflow", "nearest", "seqslam", "ablem"}


def test_speed_script_quick(tmp_path):
    speed = script("experiment_speed")
    conf = copy.deepcopy(speed.confs["quick"])
    conf.update(dim=64, table2=[[1, 40, 2], [2, 60, 3]],
                sweeps={"N": {"values": [1, 2], "m": 30, "k_max": 2}}, baselines=False)
    rows = speed.main(conf, tmp_path, workers=1, progress=False)
    assert [(r["N"], r["m"], r["k_max"]) for r in rows] == [(1, 40, 2), (2, 60, 3), (1, 30, 2), (2, 30, 2)]
    assert rows[0]["solver"] == "dp" and rows[1]["solver"] == "maxflow"
    assert all(r["total_s"] >= r["solve_s"] >= 0 for r in rows)
    assert (tmp_path / "speed.png").is_file() and (tmp_path / "table2.md").is_file()


@pytest.mark.parametrize("name", list(ex.EXPERIMENTS))
def test_every_experiment_is_tasks_then_a_reduce_behind_a_thin_script(name):
    module_name, script_name = ex.EXPERIMENTS[name]
    module = importlib.import_module(module_name)
    for attr in ("confs", "main", "make_tasks", "run_task", "write_outputs", "check_conf", "section"):
        assert callable(getattr(module, attr)) or attr == "confs", (name, attr)
    assert {"quick", "report"} <= set(module.confs)
    front = importlib.import_module(script_name)
    assert front.confs is module.confs and front.main is module.main
    # the script holds no experiment code of its own, and the report none of the experiment's
    assert len((ROOT / "scripts" / f"{script_name}.py").read_text().splitlines()) < 40
    assert f"def {name}_section" not in (ROOT / "scripts" / "report.py").read_text()
    assert "(no results: run" in module.section(None, ROOT)


def test_script_front_end_rejects_unknown_conf_with_exit_2(tmp_path):
    import subprocess

    r = subprocess.run([sys.executable, str(ROOT / "scripts" / "ablate_eta.py"), "--conf", "nope", "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "nope" in r.stderr
    assert not (tmp_path / "o").exists()


def test_cli_rejects_bad_arguments_with_exit_2(tmp_path, capsys):
    kmax = script("ablate_kmax")
    with pytest.raises(SystemExit) as e:
        ex.experiment_cli(kmax.confs, kmax.main, description="", default_conf="quick", default_out=tmp_path,
                          argv=["--conf", "nope"])
    assert e.value.code == 2 and "nope" in capsys.readouterr().err
    bad = {"bad": {**kmax.confs["quick"], "scenarios": {"x": {"preset": "no-such-preset"}}}}
    code = ex.experiment_cli(bad, kmax.main, description="", default_conf="bad", default_out=tmp_path / "o", argv=[])
    assert code == 2 and "no-such-preset" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()  # nothing written before the error


def test_report_from_outputs_links_existing_figures(setups, tmp_path):
    import re

    kmax, report = script("ablate_kmax"), script("report")
    conf = copy.deepcopy(kmax.confs["quick"])
    conf["scenarios"] = {"sync": dataset_entry(setups, "sync")}
    conf["k_max"], conf["pr_k_max"] = [1, 5], [1]
    kmax.main(conf, tmp_path / "results" / "kmax", workers=1, progress=False)
    text = report.write_report(tmp_path, report.confs["quick"]).read_text()
    assert "## 1. k_max" in text and "| sync | 1 |" in text
    # every other experiment is missing and says how to make it
    assert text.count("(no results: run") == 5  # eta, references, descriptors, speed, Gardens Point
    for link in re.findall(r"\]\((results/[^)]+)\)", text):
        assert (tmp_path / link).is_file(), link


def test_report_rejects_unknown_experiment(tmp_path):
    report = script("report")
    with pytest.raises(ex.ExperimentError, match="nope"):
        report.main({"experiments": {"nope": "quick"}}, tmp_path)
    with pytest.raises(ex.ExperimentError, match="no configuration"):
        report.main({"experiments": {"kmax": "huge"}}, tmp_path)
    assert not (tmp_path / "RESULTS.md").exists()
