"""Agents, the scoring wrapper and `placematch run-agent` on a small synthetic dataset."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import placeenv  # noqa: F401
from placeenv.agents import AGENTS, agent_class, make_agent
from placeenv.agents.base import run_episode
from placeenv.cli import main as cli
from placeenv.env import match_action
from placeenv.wrappers import LocalisationScore, summarise


def scored(dataset: Path, **kwargs) -> LocalisationScore:
    return LocalisationScore(gym.make("PlaceMatch-v0", dataset=dataset, start="first", **kwargs))


def test_registry_and_config_errors() -> None:
    assert set(AGENTS) == {"maxflow", "global", "nearest", "seqslam", "oracle", "random", "ppo"}
    with pytest.raises(ValueError, match="unknown agent 'sift'"):
        make_agent("sift")
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['windw'\]"):
        make_agent("nearest", {"windw": 3})
    assert agent_class("nearest").default_config() == make_agent("nearest").config


def test_summary_counts_by_hand(synthetic_dataset: Path) -> None:
    env = scored(synthetic_dataset, obs_type="descriptor", episode_length=4, tolerance_m=5.0)
    _, info = env.reset(seed=0)
    m = env.unwrapped.map
    actions = []
    for k in range(4):
        tf = int(info["truth"]["frame"][0])
        if k == 0:
            a = match_action(0, tf, 0.9)  # TP
        elif k == 1:
            a = match_action(0, int(np.argmin(np.abs(m.s[0] - info["s"] - 40))), 0.8)  # FP, 40 m off
        elif k == 2:
            a = match_action(0, tf, 0.2, abstain=True)  # FN (a correct guess, not committed)
        else:
            a = match_action(0, tf, 0.7)  # TP
        actions.append(a)
        _, _, terminated, truncated, info = env.step(a)
    assert truncated and not terminated  # episode_length is a time limit: the run goes on
    s = info["localisation"]
    assert (s["tp"], s["fp"], s["fn"], s["tn"]) == (2, 1, 1, 0)
    assert s["precision"] == pytest.approx(2 / 3) and s["recall"] == pytest.approx(2 / 4)
    assert s["within_5m"] == pytest.approx(2 / 3)
    errs = [r["error_m"] for r in env.rows if not r["abstain"]]
    assert s["mean_error_m"] == pytest.approx(np.mean(errs)) and s["median_error_m"] == pytest.approx(np.median(errs))
    # PR over confidences (guesses included): 0.9 TP, 0.8 FP, 0.7 TP, 0.2 TP
    pr = s["pr_curve"]
    assert pr["precision"] == pytest.approx([1.0, 1.0, 0.5, 2 / 3, 3 / 4])
    assert pr["recall"] == pytest.approx([0.0, 0.25, 0.25, 0.5, 0.75])
    assert s["precision_at_full_recall"] == 0.0  # recall never reaches 1 (the FP frame)
    assert s["recall_at_full_precision"] == pytest.approx(0.25)


def test_no_pr_curve_without_confidence(synthetic_dataset: Path) -> None:
    env = scored(synthetic_dataset, obs_type="descriptor", episode_length=3)
    env.reset(seed=0)
    for _ in range(3):
        *_, info = env.step(match_action(0, 0))
    assert "pr_curve" not in info["localisation"] and "auc" not in info["localisation"]


def test_log_csv_is_written_whole(synthetic_dataset: Path, tmp_path: Path) -> None:
    log = tmp_path / "steps.csv"
    env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", episode_length=6), log)
    agent = make_agent("nearest")
    for e in range(2):
        run_episode(env, agent, seed=e)
    env.close()
    with open(log) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 12 and {r["episode"] for r in rows} == {"0", "1"}
    assert [p.name for p in tmp_path.iterdir()] == ["steps.csv"]  # no temporary file left
    pooled = env.summary()
    assert pooled["episodes"] == 2 and pooled["steps"] == 12
    assert pooled == {"episodes": 2, **summarise(env.rows, env.unwrapped.map.s, env.unwrapped.tolerance_m)}


def test_nearest_and_seqslam_beat_chance(synthetic_dataset: Path) -> None:
    res = {}
    for name, obs in (("random", "descriptor"), ("nearest", "descriptor"), ("seqslam", "image")):
        env = scored(synthetic_dataset, obs_type=obs)
        res[name] = run_episode(env, make_agent(name), seed=0)
        env.close()
    assert res["random"]["precision"] < 0.15
    assert res["nearest"]["precision"] > res["random"]["precision"] + 0.05
    # on a dark noisy night a 11-frame sequence beats a single frame
    assert res["seqslam"]["precision"] > res["nearest"]["precision"] + 0.2
    assert 0 < res["seqslam"]["auc"] <= 1


def test_seqslam_needs_images(synthetic_dataset: Path) -> None:
    env = scored(synthetic_dataset, obs_type="descriptor")
    obs, info = env.reset(seed=0)
    agent = make_agent("seqslam")
    agent.reset(info["map"], info)
    with pytest.raises(ValueError, match="obs_type='image'"):
        agent.act(obs, info)


def test_run_agent_cli(synthetic_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    code = cli(["run-agent", "oracle", "random", "--dataset", str(synthetic_dataset), "--episodes", "2",
                "--start", "random", "--set", "random.seed=3", "--out", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    header = text.splitlines()[0].split()
    assert header == ["oracle", "random"]
    prec = next(line for line in text.splitlines() if line.startswith("precision")).split()
    assert prec[1] == "1.000" and float(prec[2]) < 0.2
    summary = json.loads((out / "summary.json").read_text())
    assert summary["agents"]["random"]["seed"] == 3 and summary["episodes"] == 2
    assert summary["results"]["oracle"]["recall"] == 1.0
    assert (out / "pr_curves.png").stat().st_size > 1000
    assert (out / "oracle.csv").is_file() and (out / "random.csv").is_file()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run-agent", "sift"], "unknown agent"),
        (["run-agent", "nearest", "--episodes", "0"], "--episodes must be >= 1"),
        (["run-agent", "nearest", "--set", "nearest.max_cost"], "AGENT.KEY=VALUE"),
        (["run-agent", "nearest", "--set", "maxflow.window=3"], "not among the agents"),
        (["run-agent", "nearest", "--set", "nearest.windw=3"], "unknown option"),
        (["run-agent", "nearest", "--dataset", "/nonexistent/ds"], "is not a folder"),
    ],
)
def test_run_agent_bad_arguments(argv: list[str], message: str, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit) as e:
        cli(argv)
    assert e.value.code == 2
    assert message in capsys.readouterr().err


def test_maxflow_agent_beats_nearest_on_a_desynchronised_night(synthetic_moderate: Path) -> None:
    res = {}
    for name in ("nearest", "maxflow"):
        env = scored(synthetic_moderate, obs_type="descriptor")
        res[name] = run_episode(env, make_agent(name), seed=0)
        env.close()
    print({k: (round(v["precision"], 3), round(v["auc"], 3)) for k, v in res.items()})
    assert res["maxflow"]["precision"] > res["nearest"]["precision"]
    assert res["maxflow"]["auc"] > res["nearest"]["auc"]
    assert res["maxflow"]["median_error_m"] < 2.0


def test_maxflow_agent_config_and_modes(synthetic_moderate: Path) -> None:
    for bad, msg in (({"window": 0}, "window"), ({"search": "beam"}, "search"), ({"eta": -1}, "eta"),
                     ({"formulation": "dual"}, "formulation"), ({"solver": "gurobi"}, "solver")):
        with pytest.raises(ValueError, match=msg):
            make_agent("maxflow", bad)
    env = scored(synthetic_moderate, obs_type="descriptor", episode_length=25)
    obs, info = env.reset(seed=0)
    # the graph search's modes (the default velocity formulation has none: see the next test)
    agent = make_agent("maxflow", {"window": 5, "relocalise_every": 7, "max_cost": 0.0, "formulation": "exact"})
    agent.reset(info["map"], info)
    modes = []
    while True:
        a = agent.act(obs, info)
        assert a["abstain"] == 1 and a["frame"] < agent.map.lengths[a["reference"]]  # max_cost 0: abstains, names a guess
        modes.append(agent.last["mode"])
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    # global until the window is full, then tracking (with periodic global checks)
    assert modes[:5] == ["global"] * 5 and "track" in modes[5:]
    assert info["localisation"]["answered"] == 0 and info["localisation"]["tp"] == 0
    assert info["localisation"]["auc"] > 0.5  # the guesses it abstained on were good


def test_maxflow_agent_velocity_default_abstains_above_max_cost(synthetic_moderate: Path) -> None:
    assert make_agent("maxflow").config["formulation"] == "velocity"
    with pytest.raises(ValueError, match="eta"):
        make_agent("maxflow", {"eta": -1})
    env = scored(synthetic_moderate, obs_type="descriptor", episode_length=20)
    obs, info = env.reset(seed=0)
    # normalised costs of real matches are negative z-scores: -50 is never reached
    agent = make_agent("maxflow", {"window": 8, "max_cost": -50.0})
    agent.reset(info["map"], info)
    while True:
        a = agent.act(obs, info)
        assert a["abstain"] == 1 and 0 <= a["frame"] < agent.map.lengths[a["reference"]]
        assert agent.last["mode"] in ("global", "track", "checked", "relocalised") and 0.0 <= float(a["confidence"]) <= 1.0
        obs, _, terminated, truncated, info = env.step(a)
        if terminated or truncated:
            break
    assert info["localisation"]["answered"] == 0 and info["localisation"]["auc"] > 0.5


def test_maxflow_online_tracker_config_and_determinism(synthetic_moderate: Path) -> None:
    from agent_runs import episode_actions

    for bad, msg in (({"online": 1}, "online must be True or False"), ({"eta": "auto"}, "eta='auto' needs the window path"),
                     ({"relocalise_every": 0}, "relocalise_every"), ({"tracker": "numba"}, "tracker must be one of compiled, loop")):
        with pytest.raises(ValueError, match=msg):
            make_agent("maxflow", bad)
    assert make_agent("maxflow", {"online": False, "eta": "auto"}).config["relocalise_every"] == 10
    assert make_agent("maxflow").config["relocalise_every"] == 50 and make_agent("maxflow").config["online"] is True
    env = gym.make("PlaceMatch-v0", dataset=synthetic_moderate, obs_type="descriptor", start="first")
    first, agent = episode_actions(env, make_agent("maxflow")), make_agent("maxflow")
    assert episode_actions(env, agent) == first  # same episode, same answers and confidences, bit for bit
    # the Python loop the compiled tracker replaced: the same answers and confidences, bit for bit
    assert make_agent("maxflow").config["tracker"] == "compiled"
    assert episode_actions(env, make_agent("maxflow", {"tracker": "loop"})) == first
    modes = [step[-1] for step in first]
    assert modes[:10] == ["global"] * 10 and modes.count("track") > len(modes) // 2
    # the window path on the same episode: a different algorithm, the same kind of answers
    window = episode_actions(env, make_agent("maxflow", {"online": False}))
    assert len(window) == len(first) and {step[-1] for step in window} == {"velocity"}
    env.close()


def test_true_negatives_where_no_reference_frame_is_close(synthetic_dataset: Path) -> None:
    # at a 0.3 m tolerance many night frames have no reference frame close enough:
    # the oracle abstains there (TN) and is still perfect
    env = scored(synthetic_dataset, obs_type="descriptor", tolerance_m=0.3, references=["dusk"])
    s = run_episode(env, make_agent("oracle"), seed=0)
    assert s["tn"] > 10 and s["fn"] == 0 and s["fp"] == 0
    assert s["precision"] == 1.0 and s["recall"] == 1.0
    assert s["tp"] + s["tn"] == s["steps"]
    # a committed answer where no match exists is a false positive
    env.reset(seed=0, options={"start": 0})
    t = env.unwrapped
    j = int(np.flatnonzero(~t._test["has_match"])[0])
    env.reset(options={"start": j})
    *_, info = env.step(match_action(0, int(t._test["truth_frame"][j, 0])))
    assert info["decision"]["outcome"] == "FP" and not info["decision"]["has_match"]


def test_run_agent_cli_runs_and_references(synthetic_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    assert cli(["run-agent", "nearest", "--dataset", str(synthetic_dataset), "--test-run", "winter",
                "--references", "day", "dusk", "--tolerance", "5", "--out", str(out)]) == 0
    env = json.loads((out / "summary.json").read_text())["env"]
    assert env["test_run"] == "winter" and env["references"] == ["day", "dusk"] and env["tolerance_m"] == 5.0
    assert json.loads((out / "summary.json").read_text())["results"]["nearest"]["steps"] == 110
    with pytest.raises(SystemExit):
        cli(["run-agent", "nearest", "--dataset", str(synthetic_dataset), "--references", "evening"])
    assert "references ['evening'] not in dataset" in capsys.readouterr().err


@pytest.mark.parametrize("config", [
    {"formulation": "paper", "eta": 0.01, "window": 6, "relocalise_every": 10},
    # rare periodic checks and a lost-track rule: relocalisations mid-track, blocks reused
    {"formulation": "exact", "relocalise_every": 40, "lost_cost": 0.3},
])
def test_maxflow_block_search_answers_as_the_whole_map(synthetic_moderate: Path, config: dict) -> None:
    from agent_runs import episode_actions

    env = gym.make("PlaceMatch-v0", dataset=synthetic_moderate, obs_type="descriptor", start="first")
    whole = make_agent("maxflow", {**config, "similarities": "map"})
    block = make_agent("maxflow", config)
    expected, got = episode_actions(env, whole), episode_actions(env, block)
    # step by step, confidences compared exactly: the blocks hold the whole-map product's bits
    assert got == expected
    modes = {step[-1] for step in got}
    assert {"global", "track"} <= modes
    assert not block._sims.whole_map and whole._sims.whole_map
    # the block search multiplied fewer map rows (this map is small: a block is a fifth of
    # a reference; test_demo.py measures the saving on a larger one)
    assert block._sims.products < whole._sims.products
    env.close()


def test_maxflow_whole_rows_when_every_frame_joins_a_global_search(synthetic_moderate: Path) -> None:
    env = gym.make("PlaceMatch-v0", dataset=synthetic_moderate, obs_type="descriptor", start="first", episode_length=30)
    for config in ({"formulation": "exact"}, {"formulation": "exact", "search": "global", "relocalise_every": 50}):
        agent = make_agent("maxflow", config)  # relocalise_every 10 <= window 10: a frame's row is needed whole
        run_episode(LocalisationScore(env), agent, seed=0)
        assert agent._sims.whole_map and agent._sims.products == 30 * len(env.unwrapped.map.stacked_descriptors())
    env.close()


def test_maxflow_block_search_falls_back_to_the_whole_map(synthetic_moderate: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from placeenv.agents import maxflow

    env = gym.make("PlaceMatch-v0", dataset=synthetic_moderate, obs_type="descriptor", start="first", episode_length=15)
    stacked = env.unwrapped.map.stacked_descriptors()
    edges = maxflow.block_edges(stacked)
    assert edges[0] == 0 and edges[-1] == len(stacked) and np.diff(edges).max() <= maxflow.BLOCK_ROWS
    probe = np.random.default_rng(5).standard_normal(stacked.shape[1]).astype(np.float32)
    full = stacked @ probe
    assert all(np.array_equal(stacked[x:y] @ probe, full[x:y]) for x, y in zip(edges[:-1], edges[1:]))
    # a BLAS whose slices never sum as the whole map: every frame gets the whole-map product
    monkeypatch.setattr(maxflow, "block_edges", lambda stacked, block_rows=maxflow.BLOCK_ROWS: None)
    monkeypatch.setattr(maxflow.WindowSimilarities, "_edges", {})
    agent = make_agent("maxflow", {"formulation": "exact", "relocalise_every": 40})
    run_episode(LocalisationScore(env), agent, seed=0)
    assert agent._sims.whole_map and agent._sims.products == 15 * len(stacked)
    with pytest.raises(ValueError, match="similarities must be one of block, map"):
        make_agent("maxflow", {"similarities": "some"})


def test_log_appends_each_episode_in_one_write(synthetic_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import os

    from placeenv import scoring

    log = tmp_path / "steps.csv"
    log.write_text("an older run's log\n")
    writes: list[int] = []
    real_write = os.write

    def counting_write(fd: int, data: bytes) -> int:
        writes.append(len(data))
        return real_write(fd, data)

    monkeypatch.setattr(os, "write", counting_write)
    env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", episode_length=6), log)
    agent = make_agent("nearest")
    for e in range(5):
        run_episode(env, agent, seed=e)
        expected = scoring.log_csv_text(env.rows)
        assert log.read_bytes() == expected.encode()  # what rewriting the whole file gave
    # the first end replaced the older file (temporary + rename); each later end appended
    # its own episode's rows in one write: the bytes per end do not grow with the log
    episode_bytes = [len(scoring.log_csv_text(env.rows[6 * e : 6 * e + 6], header=False).encode()) for e in range(1, 5)]
    assert writes == episode_bytes
    rewritten = tmp_path / "rewritten.csv"
    scoring.write_log_csv(rewritten, env.rows)
    assert log.read_bytes() == rewritten.read_bytes()
    # an unfinished episode's rows are appended on close, once
    env.reset(seed=9)
    for _ in range(3):
        env.step(match_action(0, 0, 0.5))
    env.close()
    env.close()
    assert log.read_bytes() == scoring.log_csv_text(env.rows).encode() and len(env.rows) == 33
    assert len(writes) == 5
    # a new wrapper on the same path starts a fresh file
    env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", episode_length=6), log)
    run_episode(env, agent, seed=0)
    assert log.read_bytes() == scoring.log_csv_text(env.rows).encode() and len(env.rows) == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rewritten.csv", "steps.csv"]
    env.close()


def test_window_blocks_are_never_another_maps(monkeypatch: pytest.MonkeyPatch):
    """The block search's edges are found once per map. Keyed by id() alone, a map freed
    and another allocated at its address got the freed map's edges (possibly past its end).
    Here every map has the same id(), as such maps do: each must still get its own edges."""
    from placeenv.agents import maxflow

    monkeypatch.setattr(maxflow, "id", lambda obj: 1, raising=False)  # what the old key read
    monkeypatch.setattr(maxflow.WindowSimilarities, "_edges", {})
    for i in range(6):
        n = 300 if i % 2 else 170
        stacked = np.random.default_rng(i).standard_normal((n, 32)).astype(np.float32)
        w = maxflow.WindowSimilarities(stacked, np.array([0, n]), window=4)
        want = maxflow.block_edges(stacked)
        assert want is not None and np.array_equal(w.edges, want)


def test_run_agent_episodes_start_at_different_seeded_frames(synthetic_dataset: Path, tmp_path: Path) -> None:
    # three episodes from frame 0 were one traversal three times
    starts = []
    for out in (tmp_path / "a", tmp_path / "b"):
        assert cli(["run-agent", "nearest", "--dataset", str(synthetic_dataset), "--episodes", "3", "--out", str(out)]) == 0
        rows = list(csv.DictReader((out / "nearest.csv").open()))
        starts.append([next(int(r["test_frame"]) for r in rows if r["episode"] == str(e)) for e in range(3)])
    assert len(set(starts[0])) == 3 and starts[0] == starts[1]  # different starts, the same every run
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["env"]["start"] == "random"
    # one episode is still the full traversal
    assert cli(["run-agent", "nearest", "--dataset", str(synthetic_dataset), "--out", str(tmp_path / "c")]) == 0
    assert next(csv.DictReader((tmp_path / "c" / "nearest.csv").open()))["test_frame"] == "0"


def test_run_agent_takes_a_truth(synthetic_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # a folder of run folders judged as synchronised, as compare --truth synchronised does
    import shutil

    root = tmp_path / "runs"
    for run in ("day", "dusk"):  # one length (100 frames): synchronised truth needs it
        (root / run).mkdir(parents=True)
        for p in sorted((synthetic_dataset / run / "frames").iterdir())[:100]:
            shutil.copy(p, root / run / p.name)
    with pytest.raises(SystemExit):
        cli(["run-agent", "oracle", "--dataset", str(root)])
    assert "--truth synchronised" in capsys.readouterr().err  # what the error recommends now exists
    with pytest.raises(SystemExit):
        cli(["run-agent", "oracle", "--truth", "synchronised"])
    assert "--truth goes with --dataset" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli(["run-agent", "oracle", "--dataset", str(root), "--truth", str(tmp_path / "nope.csv")])
    assert "nope.csv does not exist" in capsys.readouterr().err
    assert cli(["run-agent", "oracle", "--dataset", str(root), "--truth", "synchronised", "--test-run", "dusk",
                "--references", "day"]) == 0
    text = capsys.readouterr().out
    assert "mean error (frames)" in text and "a match is correct within 2 frames" in text


def test_pr_summary_judges_by_the_envs_verdicts_as_arc_length_does() -> None:
    # the curve is built from the rows' own correct / has_match (right on real runs, whose
    # truth is not arc length); on arc-length data it must be the arc-length curve exactly,
    # rows without a true match included (an FP when accepted, never a positive)
    from aligner.matches import Matches
    from aligner.metrics import GroundTruth, auc, pr_curve
    from placeenv.scoring import pr_summary

    rng = np.random.default_rng(0)
    ref_s = [np.arange(0.0, 100.0, 2.0), np.arange(0.0, 60.0, 1.5)]
    rows, tol = [], 3.0
    for j in range(60):
        s = float(rng.uniform(0, 130))  # beyond 100 m: no true match in either reference
        ref = int(rng.integers(-1, 2))
        frame = int(rng.integers(len(ref_s[ref]))) if ref >= 0 else -1
        has = bool(min(np.abs(r - s).min() for r in ref_s) <= tol)
        correct = ref >= 0 and abs(ref_s[ref][frame] - s) <= tol
        rows.append({"s": s, "reference": ref, "frame": frame, "confidence": float(rng.random()),
                     "correct": correct, "has_match": has, "abstain": False})
    assert any(not r["has_match"] and r["reference"] >= 0 for r in rows)  # the case that matters
    got = pr_summary(rows, ref_s, tol)
    ref = np.array([r["reference"] for r in rows])
    frame = np.array([r["frame"] for r in rows])
    conf = np.array([r["confidence"] for r in rows])
    lf = np.full((2, 60), -1)
    lc = np.full((2, 60), np.inf)
    g = ref >= 0
    lf[ref[g], np.flatnonzero(g)] = frame[g]
    lc[ref[g], np.flatnonzero(g)] = 1 - conf[g]
    m = Matches("agent", ref, frame, np.where(g, 1 - conf, np.inf), lf, lc)
    want = pr_curve(m, GroundTruth.from_arclength(np.array([r["s"] for r in rows]), ref_s, tol))
    assert got["auc"] == pytest.approx(auc(want))
    assert got["pr_curve"]["recall"] == pytest.approx(want.recall.tolist())
    assert got["pr_curve"]["precision"] == pytest.approx(want.precision.tolist())
