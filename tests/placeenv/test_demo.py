"""PlaceMatch-v0 on the rendered "demo" scenario (generated once into this session's cache).

Kept in one file so that `pytest -n 2 --dist loadfile` renders the scenario on one worker.
"""
from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import placeenv  # noqa: F401
from placeenv import scenario
from placeenv.agents import make_agent
from placeenv.agents.base import run_episode
from placeenv.wrappers import LocalisationScore

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo_root(cache_dir: Path) -> Path:
    """gym.make with no arguments: the demo scenario, rendered on first use."""
    mp = pytest.MonkeyPatch()
    mp.setenv("PLACEMATCH_CACHE", str(cache_dir))
    env = gym.make("PlaceMatch-v0", progress=False)
    root = env.unwrapped.dataset.root
    env.close()
    mp.undo()
    return root


def test_default_make_is_the_cached_demo(demo_root: Path, cache_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    assert demo_root.parent == cache_dir / "scenarios" and demo_root.name.startswith("demo-seed0-")

    def no_render(*args: object, **kwargs: object) -> Path:
        raise AssertionError("the second make rendered again")

    monkeypatch.setattr(scenario, "_generate", no_render)
    env = gym.make("PlaceMatch-v0")
    base = env.unwrapped
    assert base.dataset.root == demo_root
    assert base.map.names == ("day", "dusk", "winter") and base.test_runs == ("night",)
    assert env.observation_space.shape == (120, 160, 3)
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["map"] is base.map
    env.close()


def test_check_env_on_demo(demo_root: Path) -> None:
    env = gym.make("PlaceMatch-v0", dataset=demo_root, render_mode="rgb_array").unwrapped
    check_env(env)
    env.close()


def test_oracle_and_random_on_demo(demo_root: Path) -> None:
    env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=demo_root, obs_type="descriptor", start="first"))
    s = run_episode(env, make_agent("oracle"), seed=0)
    assert s["precision"] == 1.0 and s["recall"] == 1.0
    r = run_episode(env, make_agent("random", {"seed": 0}), seed=0)
    m = env.unwrapped.map
    test_s = np.array([row["s"] for row in env.rows[-r["steps"] :]])
    chance = (np.abs(np.concatenate(m.s)[None] - test_s[:, None]) <= env.unwrapped.tolerance_m).mean()
    assert abs(r["precision"] - chance) < 4 * np.sqrt(chance * (1 - chance) / r["steps"])
    env.close()


def test_maxflow_beats_nearest_day_to_night(demo_root: Path) -> None:
    """The demo's night run (speed 5-11 m/s, right of the road) against its day run (8 m/s, left)."""
    res = {}
    for name in ("nearest", "maxflow"):
        env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=demo_root, obs_type="descriptor", start="first",
                                         references=["day"], tolerance_m=10.0))
        res[name] = run_episode(env, make_agent(name), seed=0)
        env.close()
    print({k: {f: round(v[f], 3) for f in ("precision", "auc", "mean_error_m")} for k, v in res.items()})
    nn, mf = res["nearest"], res["maxflow"]
    assert mf["steps"] == nn["steps"] > 100
    # measured: precision 0.767 vs 0.497, AUC 0.634 vs 0.289, mean error 17 m vs 50 m
    assert mf["precision"] >= nn["precision"] + 0.03
    assert mf["auc"] >= nn["auc"] + 0.03
    assert mf["mean_error_m"] < nn["mean_error_m"]


@pytest.mark.parametrize("config, max_share", [
    ({"formulation": "exact", "relocalise_every": 50}, 0.6),
    # often lost: many global searches, each needing whole rows
    ({"formulation": "paper", "eta": 0.01, "relocalise_every": 30, "lost_cost": 0.5}, 1.0),
])
def test_maxflow_block_search_answers_as_the_whole_map_on_demo(demo_root: Path, config: dict, max_share: float) -> None:
    """A whole demo episode: the block search's answers are the whole-map product's, step by step."""
    from agent_runs import episode_actions

    env = gym.make("PlaceMatch-v0", dataset=demo_root, obs_type="descriptor", start="first")
    whole = make_agent("maxflow", {**config, "similarities": "map"})
    block = make_agent("maxflow", config)
    expected, got = episode_actions(env, whole), episode_actions(env, block)
    assert got == expected and len(got) == 189  # confidences compared exactly
    assert {"global", "track"} <= {step[-1] for step in got}
    assert not block._sims.whole_map
    assert block._sims.products < max_share * whole._sims.products  # map rows multiplied
    env.close()


@pytest.mark.parametrize("config", [{}, {"lost_cost": -1.0, "relocalise_every": 20}])
def test_velocity_tracker_compiled_answers_as_the_loop_on_demo(demo_root: Path, config: dict) -> None:
    """The default agent on a whole demo episode (3 references): the compiled tracker's
    per-step answers, confidences, every reference's frame, score and mode equal the
    Python loop's bit for bit; a tracked step multiplies the sample and the bands only."""
    env = gym.make("PlaceMatch-v0", dataset=demo_root, obs_type="descriptor", start="first")
    runs = {}
    for impl in ("loop", "compiled"):
        agent = make_agent("maxflow", {**config, "tracker": impl})
        obs, info = env.reset(seed=0)
        agent.reset(info["map"], info)
        steps, rows = [], []
        while True:
            before = agent._tracker.products
            a = agent.act(obs, info)
            rows.append((agent.last["modes"], agent._tracker.products - before))
            steps.append((int(a["reference"]), int(a["frame"]), float(a["confidence"]).hex(), agent.last["frame"].tolist(),
                          [float(c).hex() for c in agent.last["cost"]], agent.last["modes"]))
            obs, _, terminated, truncated, info = env.step(a)
            if terminated or truncated:
                break
        runs[impl] = steps, rows, agent._tracker
    assert runs["compiled"][0] == runs["loop"][0] and len(runs["loop"][0]) == 189
    _, rows, tracker = runs["compiled"]
    modes = {m for step_modes, _ in rows for m in step_modes}
    assert {"global", "track", "relocalised"} <= modes
    tracked = {n for step_modes, n in rows if set(step_modes) == {"track"}}
    map_rows = int(tracker.offsets[-1])
    # never the whole map while tracking: the 3 x 32 sample rows and 3 bands of 21
    assert tracked == {tracker.sample_idx.size + 3 * (2 * tracker.half_width + 1)} and max(tracked) < map_rows / 3
    env.close()
