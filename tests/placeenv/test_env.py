"""PlaceMatch-v0 on small synthetic datasets: API conformance, determinism, actions, scoring."""
from __future__ import annotations

import pickle
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import placeenv
from placeenv.agents import make_agent
from placeenv.agents.base import run_episode
from placeenv.env import InvalidActionError, MatchSpace, PlaceMatchEnv, match_action
from placeenv.wrappers import LOG_FIELDS, LocalisationScore


@pytest.fixture(scope="module")
def env(synthetic_dataset: Path) -> PlaceMatchEnv:
    e = gym.make("PlaceMatch-v0", dataset=synthetic_dataset, render_mode="rgb_array")
    yield e
    e.close()


def test_import_is_light_and_registers(synthetic_dataset: Path) -> None:
    assert placeenv.ENV_ID in gym.registry
    assert gym.spec("PlaceMatch-v0").entry_point == "placeenv.env:PlaceMatchEnv"
    # importing placeenv, or making the env from a dataset already on disk (a fresh
    # interpreter), must not load the renderer
    import subprocess

    code = (
        "import sys, placeenv; a = 'pyrender' in sys.modules; import gymnasium as gym; "
        f"gym.make('PlaceMatch-v0', dataset={str(synthetic_dataset)!r}, obs_type='descriptor').reset(seed=0); "
        "print(a, 'pyrender' in sys.modules, 'scenes.render' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["False", "False", "False"]


@pytest.mark.parametrize("code", [
    # placeenv first: gymnasium is not imported by it, and the envs appear once it is
    "import sys, placeenv; assert 'gymnasium' not in sys.modules; import gymnasium as gym",
    # the command's module (every placematch command imports it) does not import gymnasium either
    "import sys, placeenv.cli; assert 'gymnasium' not in sys.modules; from gymnasium.envs.registration import registry; import gymnasium as gym",
    "import gymnasium as gym, placeenv",
    "import gymnasium as gym",  # gym.make('placeenv:...') imports placeenv itself
])
def test_registered_whichever_is_imported_first(synthetic_dataset: Path, code: str) -> None:
    namespace = "" if "placeenv" in code else "placeenv:"
    code += (f"; e = gym.make('{namespace}PlaceMatch-v0', dataset={str(synthetic_dataset)!r}, obs_type='descriptor'); "
             "print(type(e.unwrapped).__name__, sorted(i for i in gym.registry if i.startswith('PlaceMatch')), "
             "type(sys.modules['gymnasium'].__loader__).__name__)")
    code = "import sys; " + code
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    # all three registered; gymnasium keeps its own loader (the hook only watches it load)
    assert out.stdout.split() == ["PlaceMatchEnv", "['PlaceMatch-v0',", "'PlaceMatchDiscrete-v0',", "'PlaceMatchWindowed-v0']",
                                  "SourceFileLoader"]


def test_namespaced_make(synthetic_dataset: Path) -> None:
    e = gym.make("placeenv:PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor")
    assert isinstance(e.unwrapped, PlaceMatchEnv)
    e.close()


@pytest.mark.parametrize("obs_type", ["image", "descriptor"])
def test_check_env(synthetic_dataset: Path, obs_type: str) -> None:
    # made through gym.make so that it has a spec: check_env then also tries other render modes
    e = gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type=obs_type, render_mode="rgb_array").unwrapped
    with _no_gym_warnings():
        check_env(e)
    e.close()


_REGISTERED_IDS = sorted(i for i, spec in gym.registry.items()
                         if isinstance(spec.entry_point, str) and spec.entry_point.startswith("placeenv."))


def test_every_id_is_checked() -> None:
    # the parametrisation below reads the registry: a new id is checked without editing it
    assert set(_REGISTERED_IDS) >= {placeenv.ENV_ID, placeenv.DISCRETE_ENV_ID, placeenv.WINDOWED_ENV_ID}


@pytest.mark.parametrize("env_id", _REGISTERED_IDS)
def test_check_env_on_every_registered_id_headless(synthetic_dataset: Path, env_id: str,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    # as a user makes it (gym.make, default render_mode and observations), on a machine
    # without a display, and without skip_render_check: check_env also makes the env with
    # every declared render mode, "human" included, and compares two seeded steps' infos
    from placeenv import render

    monkeypatch.setenv("SDL_VIDEODRIVER", "")  # so that the fallback's setting is undone afterwards
    for var in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(render, "_HIDDEN_WINDOW_WARNED", False)
    e = gym.make(env_id, dataset=synthetic_dataset, episode_length=8)
    import warnings

    with warnings.catch_warnings(record=True) as log:
        warnings.simplefilter("always")
        check_env(e)
    e.close()
    msgs = [str(w.message) for w in log if not issubclass(w.category, DeprecationWarning)]
    # the only warnings: gym.make's wrappers (check_env advises .unwrapped, a user passes
    # what gym.make returned) and, once, the hidden window
    unexpected = [m for m in msgs if "different from the unwrapped version" not in m and "the window is hidden" not in m]
    assert not unexpected, unexpected
    assert sum("the window is hidden" in m for m in msgs) == 1


class _no_gym_warnings:
    """check_env reports problems as warnings too: none may appear."""

    def __enter__(self) -> None:
        import warnings

        self._cm = warnings.catch_warnings(record=True)
        self._log = self._cm.__enter__()
        warnings.simplefilter("always")

    def __exit__(self, *exc: object) -> None:
        self._cm.__exit__(*exc)
        msgs = [str(w.message) for w in self._log if not issubclass(w.category, DeprecationWarning)]
        assert not msgs, msgs


def test_spaces_and_map(env: gym.Env) -> None:
    base = env.unwrapped
    m = base.map
    assert m.names == ("day", "dusk", "winter")
    assert m.lengths == (120, 100, 110)
    assert env.observation_space.shape == (48, 64, 3) and env.observation_space.dtype == np.uint8
    assert isinstance(env.action_space, MatchSpace)
    obs, info = env.reset(seed=3)
    assert info["map"] is m
    assert obs.shape == (48, 64, 3) and obs in env.observation_space
    for d in m.descriptors:
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-5)
        assert not d.flags.writeable
    # sampled actions never point past the end of a shorter reference
    env.action_space.seed(0)
    for _ in range(500):
        a = env.action_space.sample()
        assert a["frame"] < m.lengths[a["reference"]]
        assert a in env.action_space
    assert {"abstain": 0, "reference": 1, "frame": 105, "confidence": np.array(0.5, np.float32)} not in env.action_space


def test_same_seed_same_episode_different_seeds_differ(synthetic_dataset: Path) -> None:
    def episode(seed: int) -> tuple[list[np.ndarray], list[np.ndarray], list[float]]:
        e = gym.make("PlaceMatch-v0", dataset=synthetic_dataset)
        obs, info = e.reset(seed=seed)
        e.action_space.seed(seed)
        frames, truths, s = [obs], [info["truth"]["frame"]], [info["s"]]
        done = False
        while not done:
            obs, _, terminated, truncated, info = e.step(e.action_space.sample())
            done = terminated or truncated
            frames.append(obs)
            truths.append(info["truth"]["frame"])
            s.append(info["s"])
        e.close()
        return frames, truths, s

    a, b, c = episode(7), episode(7), episode(8)
    assert len(a[0]) == len(b[0])
    assert all(np.array_equal(x, y) for x, y in zip(a[0], b[0]))
    assert all(np.array_equal(x, y) for x, y in zip(a[1], b[1]))
    assert a[2] == b[2]
    assert a[2][0] != c[2][0]  # a different start on the route
    assert len(a[0]) >= 140 // 2


def test_start_first_and_episode_length(synthetic_dataset: Path) -> None:
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", start="random", episode_length=30)
    starts = set()
    for seed in range(10):
        _, info = e.reset(seed=seed)
        assert info["episode_length"] == 30 and 0 <= info["start_frame"] <= 140 - 30
        starts.add(info["start_frame"])
    assert len(starts) > 3
    _, info = e.reset(options={"start": 135})
    assert info["episode_length"] == 5
    f = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", start="first")
    _, info = f.reset(seed=11)
    assert info["start_frame"] == 0 and info["episode_length"] == 140


def test_rewards_and_outcomes(synthetic_dataset: Path) -> None:
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", start="first", tolerance_m=5.0,
                      reward_correct=2.0, reward_wrong=-3.0, reward_abstain=0.5)
    _, info = e.reset(seed=0)
    m = e.map
    # the true frame in reference 0 is correct, one 60 m away is wrong
    tf = int(info["truth"]["frame"][0])
    _, r, _, _, info2 = e.step(match_action(0, tf, 0.9))
    assert r == 2.0 and info2["decision"]["outcome"] == "TP"
    assert info2["decision"]["error_m"] == pytest.approx(abs(m.s[0][tf] - info["s"]))
    tf = int(info2["truth"]["frame"][0])
    far = int(np.argmin(np.abs(m.s[0] - (info2["s"] + 60.0))))
    _, r, _, _, info3 = e.step(match_action(0, far))
    assert r == -3.0 and info3["decision"]["outcome"] == "FP"
    # no confidence given: the key is left out (NaN would make two equal infos unequal)
    assert info3["decision"]["error_m"] > 50 and "confidence" not in info3["decision"]
    assert info2["decision"]["confidence"] == pytest.approx(0.9)
    _, r, _, _, info4 = e.step({"abstain": 1})
    assert r == 0.5 and info4["decision"]["outcome"] == "FN" and info4["decision"]["reference"] == -1
    assert "error_m" not in info4["decision"]  # no guess, no error


def test_invalid_actions(synthetic_dataset: Path) -> None:
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor")
    e.reset(seed=0)
    bad = [
        (5, "must be a dict"),
        ({"reference": 3, "frame": 0}, "reference 3 is out of range"),
        ({"reference": 1, "frame": 100}, "past the end of reference 1"),
        ({"reference": 0, "frame": -1}, "out of range"),
        ({"reference": 0, "frame": np.array([1, 2])}, "must be a scalar"),
        ({"reference": np.zeros((1, 1), int), "frame": 0}, "must be a scalar"),
        ({"reference": 0, "frame": 1.5}, "must be an integer"),
        ({"reference": 0}, "needs both"),
        ({"reference": 0, "frame": 1, "speed": 2}, "unknown key"),
        ({"reference": 0, "frame": 1, "confidence": 1.5}, "outside [0, 1]"),
        ({"reference": 0, "frame": 1, "confidence": np.ones(2)}, "scalar"),
    ]
    for action, message in bad:
        with pytest.raises(InvalidActionError, match=message.replace("[", r"\[").replace("]", r"\]")):
            e.step(action)
    assert issubclass(InvalidActionError, ValueError)
    # a rejected action did not advance the episode
    _, info = e.reset(seed=0)
    start = info["test_frame"]
    with pytest.raises(InvalidActionError):
        e.step({"reference": 9, "frame": 0})
    _, _, _, _, info = e.step(match_action(0, 0))
    assert info["decision"]["test_frame"] == start


def test_the_end_of_the_test_run_terminates_a_time_limit_truncates(synthetic_dataset: Path) -> None:
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", start="first")
    e.reset(seed=0)
    m = len(e._tests["night"]["s"])
    ends = [e.step(match_action(0, 0))[2:4] for _ in range(m)]
    assert ends[-1] == (True, False) and set(ends[:-1]) == {(False, False)}
    # a time limit that ends exactly at the run's end: the run is done, so terminated
    e.reset(seed=0, options={"start": m - 2})
    e.configure({"episode_length": 2})
    e.reset(seed=0, options={"start": m - 2})
    assert [e.step(match_action(0, 0))[2:4] for _ in range(2)] == [(False, False), (True, False)]
    e.reset(seed=0, options={"start": 0})
    assert [e.step(match_action(0, 0))[2:4] for _ in range(2)] == [(False, False), (False, True)]
    e.close()


def test_step_before_reset_and_after_end(synthetic_dataset: Path) -> None:
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", episode_length=3)
    with pytest.raises(ResetNeeded):
        e.step(match_action(0, 0))
    e.reset(seed=0)
    ends = [e.step(match_action(0, 0))[2:4] for _ in range(3)]
    # episode_length is a time limit: truncated, not terminated (Gymnasium's convention)
    assert ends == [(False, False), (False, False), (False, True)]
    with pytest.raises(ResetNeeded, match="episode has ended"):
        e.step(match_action(0, 0))
    e.reset()
    e.step(match_action(0, 0))  # usable again after reset
    wrapped = gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor")
    with pytest.raises(ResetNeeded):
        wrapped.step(match_action(0, 0))


def test_bad_arguments_fail_before_work(synthetic_dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="obs_type"):
        PlaceMatchEnv(dataset=synthetic_dataset, obs_type="pixels")
    with pytest.raises(ValueError, match="does not exist"):
        PlaceMatchEnv(dataset=tmp_path / "nowhere")
    with pytest.raises(ValueError, match="test_run"):
        PlaceMatchEnv(dataset=synthetic_dataset, test_run="evening")
    with pytest.raises(ValueError, match="both test and reference"):
        PlaceMatchEnv(dataset=synthetic_dataset, test_run="night", references=["night", "day"])
    with pytest.raises(ValueError, match="either dataset or scenario"):
        PlaceMatchEnv(dataset=synthetic_dataset, scenario="demo")
    with pytest.raises(ValueError, match="unknown descriptor"):
        PlaceMatchEnv(dataset=synthetic_dataset, descriptor="sift")


def test_several_test_runs(synthetic_dataset: Path) -> None:
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", test_run=["night", "winter"], references=["day", "dusk"])
    seen = {e.reset(seed=s)[1]["test_run"] for s in range(12)}
    assert seen == {"night", "winter"}
    assert e.map.names == ("day", "dusk")
    assert e.reset(options={"test_run": "winter"})[1]["test_run"] == "winter"


def test_render(env: gym.Env) -> None:
    env.reset(seed=0)
    before = env.render()
    env.step(env.action_space.sample())
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[1] == 3 * img.shape[0] * 64 // 48
    assert img.shape[0] >= 240  # small frames are enlarged so the labels are legible
    assert not np.array_equal(before, img)


def test_map_pickles_cheaply(env: gym.Env) -> None:
    m = env.unwrapped.map
    blob = pickle.dumps(m)
    # memory-mapped descriptors travel as file names, not as their bytes
    assert len(blob) < sum(d.nbytes for d in m.descriptors) / 4
    m2 = pickle.loads(blob)
    assert m2.names == m.names
    for a, b in zip(m.descriptors, m2.descriptors):
        assert np.array_equal(a, b)


def test_descriptor_observations_match_the_map(synthetic_dataset: Path) -> None:
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", test_run="day", references=["dusk"])
    obs, info = e.reset(options={"start": 10})
    # the same frame described from its pixels gives the cached descriptor
    img = e.dataset["day"].images()[10]
    assert np.allclose(e.map.describe(img)[0], obs, atol=1e-5)


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_vector_envs(synthetic_dataset: Path, mode: str) -> None:
    envs = gym.make_vec("PlaceMatch-v0", num_envs=4, vectorization_mode=mode,
                        dataset=str(synthetic_dataset), obs_type="descriptor", episode_length=5)
    try:
        obs, info = envs.reset(seed=42)
        assert obs.shape == (4, envs.single_observation_space.shape[0])
        envs.action_space.seed(0)
        rewards = []
        for _ in range(12):  # past the episode ends: the sub-envs autoreset
            action = envs.action_space.sample()
            assert (action["frame"] < np.array([120, 100, 110])[action["reference"]]).all()
            obs, r, term, trunc, info = envs.step(action)
            rewards.append(r)
        assert np.asarray(rewards).shape == (12, 4)
        assert set(np.unique(np.asarray(rewards))) <= {-1.0, 0.0, 1.0}
    finally:
        envs.close()


def test_oracle_is_perfect_and_random_is_chance(synthetic_dataset: Path, tmp_path: Path) -> None:
    log = tmp_path / "log" / "oracle.csv"
    env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", start="first"), log_path=log)
    s = run_episode(env, make_agent("oracle"), seed=0)
    assert s["precision"] == 1.0 and s["recall"] == 1.0 and s["fp"] == 0 and s["steps"] == 140
    assert s["auc"] == pytest.approx(1.0) and s["precision_at_full_recall"] == 1.0
    assert s["within_5m"] == 1.0
    rows = log.read_text().splitlines()
    assert rows[0].split(",") == list(LOG_FIELDS) and len(rows) == 141
    env.close()

    # chance: a uniform frame of a uniform... of all map frames is correct with the
    # probability that it lies within tolerance; compute it from the ground truth
    env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", start="first"))
    agent = make_agent("random", {"seed": 1})
    for e in range(5):
        run_episode(env, agent, seed=e)
    m = env.unwrapped.map
    all_s = np.concatenate(m.s)
    test_s = np.array([r["s"] for r in env.rows])
    p = (np.abs(all_s[None, :] - test_s[:, None]) <= env.unwrapped.tolerance_m).mean(axis=1)
    n = len(p)
    summ = env.summary()
    expected, sd = p.mean(), np.sqrt((p * (1 - p)).sum()) / n
    assert abs(summ["precision"] - expected) < 4 * sd, (summ["precision"], expected, sd)
    assert summ["precision"] < 0.2
    env.close()
