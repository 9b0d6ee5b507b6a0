"""PlaceMatch-v0 on real runs: a VPR-Bench folder and a folder of run folders plus a truth file."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import placeenv  # noqa: F401  (registers PlaceMatch-v0)
from placeenv.env import match_action

N_REF = 24


def frames(folder: Path, n: int, seed: int, width: int = 400) -> None:
    """Wide noisy frames (shrunk to 320 wide when brought in); frame k is a blurred stripe pattern."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True)
    for k in range(n):
        im = np.zeros((100, width, 3), np.uint8)
        im[:, (7 * k) % width :: 37] = 200
        im = cv2.GaussianBlur(im, (9, 9), 3) + rng.integers(0, 20, im.shape, dtype=np.uint8)
        cv2.imwrite(str(folder / f"{k:05d}.jpg"), im)


@pytest.fixture(scope="module")
def vpr(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("vpr") / "corridor"
    frames(root / "ref", N_REF, 1)
    frames(root / "query", N_REF // 2, 2)
    gt = np.empty((N_REF // 2, 2), dtype=object)
    for q in range(N_REF // 2):
        gt[q, 0], gt[q, 1] = q, [2 * q, 2 * q + 1] if q != 3 else []  # query 3 has no true match
    np.save(root / "ground_truth_new.npy", gt, allow_pickle=True)
    return root


def test_vprbench_folder_in_the_env(vpr):
    env = gym.make("PlaceMatch-v0", dataset=vpr, obs_type="descriptor", start="first").unwrapped
    assert env.map.names == ("ref",) and env.map.lengths == (N_REF,)
    obs, info = env.reset(seed=0)
    assert info["test_run"] == "query" and info["episode_length"] == N_REF // 2
    meta = json.loads((env.dataset.root / "dataset.json").read_text())
    assert meta["real"]["layout"] == "vpr-bench" and meta["real"]["sizes"]["ref"] == [320, 80]  # shrunk, not kept 400
    outcomes = []
    for j in range(N_REF // 2):
        assert info["truth"]["has_match"] == (j != 3)
        # answer the second listed frame for even queries (correct), a far frame for odd ones (wrong)
        guess = 2 * j + 1 if j % 2 == 0 else (2 * j + 9) % N_REF
        obs, reward, terminated, _, info = env.step(match_action(0, guess, 0.5))
        d = info["decision"]
        outcomes.append(d["outcome"])
        assert d["correct"] == (j % 2 == 0 and j != 3)
        assert reward == (1.0 if d["correct"] else -1.0)
    assert terminated and outcomes.count("TP") == 6
    check_env(gym.make("PlaceMatch-v0", dataset=vpr, obs_type="descriptor").unwrapped, skip_render_check=True)


def test_runs_folder_with_correspondence_in_the_env(tmp_path, vpr):
    root = tmp_path / "runs"
    for run in ("query", "ref"):
        (root / run).mkdir(parents=True)
        for p in sorted((vpr / run).iterdir()):
            (root / run / p.name).symlink_to(p)
    (root / "correspondence.csv").write_text(
        "test_frame,ref_frame\n" + "".join(f"{q},{2 * q}\n" for q in range(N_REF // 2)))
    env = gym.make("PlaceMatch-v0", dataset=root, start="first").unwrapped
    obs, info = env.reset(seed=0)
    assert obs.shape == (80, 320, 3)  # observations at the working size, like the map
    # correspondence CSV: ±2 frames by default
    _, _, _, _, info = env.step(match_action(0, 2, 1.0))
    assert info["decision"]["correct"] and info["decision"]["error_m"] == 2.0
    _, _, _, _, info = env.step(match_action(0, 5, 1.0))
    assert not info["decision"]["correct"] and info["decision"]["outcome"] == "FP"
    assert env.render_mode is None
    # a source that changes is brought in again, not served stale
    first = env.dataset.root
    (root / "correspondence.csv").write_text("test_frame,ref_frame\n0,0\n")
    env2 = gym.make("PlaceMatch-v0", dataset=root).unwrapped
    assert env2.dataset.root != first and env2.reset(seed=0)[1]["truth"]["has_match"] in (True, False)


def test_bad_real_dataset_is_named(tmp_path):
    (tmp_path / "a").mkdir()
    with pytest.raises(ValueError, match="no known layout"):
        gym.make("PlaceMatch-v0", dataset=tmp_path)


def test_features_given_with_real_runs(vpr, tmp_path):
    # one-hot "descriptors" that name the place: the nearest-descriptor answer is then the truth
    q = np.zeros((N_REF // 2, N_REF), np.float32)
    q[np.arange(N_REF // 2), 2 * np.arange(N_REF // 2)] = 3.0
    feats = tmp_path / "feats"
    feats.mkdir()
    np.save(feats / "query.npy", q)
    np.save(feats / "ref.npy", np.eye(N_REF, dtype=np.float32))
    env = gym.make("PlaceMatch-v0", dataset={"root": vpr, "features": feats}, descriptor="features",
                   obs_type="descriptor", start="first").unwrapped
    assert env.map.descriptor_dim == N_REF
    obs, info = env.reset(seed=0)
    np.testing.assert_allclose(np.linalg.norm(obs), 1.0, rtol=1e-6)  # stored L2-normalised
    for j in range(N_REF // 2):
        guess = int(np.argmax(env.map.descriptors[0] @ obs))
        assert guess == 2 * j
        obs, _, _, _, info = env.step(match_action(0, guess, 1.0))
        assert info["decision"]["correct"] == (j != 3)
    with pytest.raises(ValueError, match="new frames cannot be described"):
        env.map.describe(np.zeros((80, 320, 3), np.uint8))
    np.save(feats / "query.npy", q[:-1])  # one row short: named before anything is built
    with pytest.raises(ValueError, match="has 11 rows but the run has 12 frames"):
        gym.make("PlaceMatch-v0", dataset={"root": vpr, "features": feats}, descriptor="features")


def test_synchronised_runs_folder_in_the_env(tmp_path, vpr):
    root = tmp_path / "seasons"
    for run, n in (("summer", N_REF), ("winter", N_REF)):
        (root / run).mkdir(parents=True)
        for p in sorted((vpr / "ref").iterdir())[:n]:
            (root / run / p.name).symlink_to(p)
    env = gym.make("PlaceMatch-v0", dataset={"root": root, "truth": "synchronised", "test_run": "winter"},
                   start="first").unwrapped
    _, info = env.reset(seed=0)
    assert info["test_run"] == "winter" and env.map.names == ("summer",)
    _, _, _, _, info = env.step(match_action(0, 2, 1.0))  # ±2 frames
    assert info["decision"]["correct"]
    _, _, _, _, info = env.step(match_action(0, 4, 1.0))  # frame 1 answered 4: off by 3
    assert not info["decision"]["correct"] and info["decision"]["error_m"] == 3.0


def test_run_agent_on_frame_truth_reports_frames_not_metres(vpr, capsys):
    # VPR-Bench lists frames: errors and their "within" shares are in frames, and the
    # tolerance said is the truth's own (±2 frames), not --tolerance's metres
    from placeenv.cli import main as cli

    assert cli(["run-agent", "oracle", "nearest", "--dataset", str(vpr)]) == 0
    text = capsys.readouterr().out
    labels = [line.rsplit(None, 2)[0].strip() for line in text.splitlines()[1:-1]]
    assert "mean error (frames)" in labels and "within 5 frames" in labels
    assert not any(label.endswith(" m") or "(m)" in label for label in labels)
    assert "P@100R (VPR_Tutorial)" in labels and "P@100R" not in labels
    # VPR-Bench's lists hold every correct frame: no extra tolerance
    assert text.splitlines()[-1].startswith("a match is correct within 0 frames; P@100R (VPR_Tutorial): ")
    # the PR curve is judged by the same truth (it used arc length, which finds no match here: "-")
    auc = next(line for line in text.splitlines() if line.startswith("AUC")).split()
    assert auc[2] != "-" and 0.0 <= float(auc[2]) <= 1.0
    env = gym.make("PlaceMatch-v0", dataset=vpr, obs_type="descriptor").unwrapped
    assert env.error_unit == "frames"
    env.close()
