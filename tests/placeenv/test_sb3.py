"""Stable-Baselines3 on PlaceMatch-v0's discrete wrappers (`make test-rl`; skipped without the [rl] extra)."""
from __future__ import annotations

import importlib.util
import json
import sys
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import placeenv  # noqa: F401  (registers the ids)
from placeenv.cli import main as cli
from placeenv.env import PlaceMatchEnv
from placeenv.wrappers import WindowedMatch

sb3 = pytest.importorskip("stable_baselines3")
pytestmark = pytest.mark.rl

from stable_baselines3 import PPO  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402

# tiny networks on a shared machine: more torch threads only contend
pytest.importorskip("torch").set_num_threads(1)

ROOT = Path(__file__).resolve().parents[2]


def _train_agent_module():
    spec = importlib.util.spec_from_file_location("train_agent", ROOT / "scripts" / "train_agent.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules["train_agent"] = mod
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("env_id", ["PlaceMatchDiscrete-v0", "PlaceMatchWindowed-v0"])
def test_sb3_check_env_is_clean(synthetic_dataset: Path, env_id: str) -> None:
    e = gym.make(env_id, dataset=synthetic_dataset, episode_length=8)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(e, warn=True)
    msgs = [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)]
    assert not msgs, msgs
    e.close()


def test_ppo_trains_on_the_discrete_wrapper_and_round_trips(synthetic_dataset: Path, tmp_path: Path) -> None:
    env = gym.make("PlaceMatchDiscrete-v0", dataset=synthetic_dataset, episode_length=20)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32]})
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=384)
    assert model.num_timesteps >= 384
    assert any(not np.allclose(a.numpy(), b.detach().numpy()) for a, b in zip(before, model.policy.parameters()))
    path = tmp_path / "ppo_discrete.zip"
    model.save(str(path))
    loaded = PPO.load(str(path), device="cpu")
    obs, _ = env.reset(seed=1)
    for _ in range(10):
        a, _ = model.predict(obs, deterministic=True)
        b, _ = loaded.predict(obs, deterministic=True)
        assert a == b and env.action_space.contains(int(a))
        obs, *_ = env.step(int(a))
    env.close()


def test_trained_policy_runs_as_an_agent(synthetic_dataset: Path, tmp_path: Path) -> None:
    ta = _train_agent_module()
    refs = ["day", "winter"]
    conf = {
        **ta.confs["tiny"],
        "train": [{"dataset": str(synthetic_dataset), "test_run": "dusk", "references": refs}],
        "eval": [{"dataset": str(synthetic_dataset), "test_run": "night", "references": refs}],
        "timesteps": 256, "eval_every": 128,
    }
    out = tmp_path / "trained"
    report = ta.main(conf, out, progress=False)
    assert (out / "model.zip").is_file() and (out / "learning_curve.png").stat().st_size > 1000
    record = json.loads((out / "model.json").read_text())
    assert record["seed"] == 0 and record["wrapper"]["window"] == 2
    assert record["wrapper"]["proposer_config"]["window"] == 10  # max-flow's full configuration is recorded
    res = report["results"]["ds"]
    assert set(res) >= {"ppo", "maxflow", "nearest", "random", "oracle"} and res["oracle"]["precision"] == 1.0
    assert "ppo" in (out / "report.md").read_text()

    # the agent acts exactly as the policy does inside the wrapper it was trained in
    model = PPO.load(str(out / "model.zip"), device="cpu")
    wrapped = WindowedMatch(PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", test_run="night",
                                          references=refs, start="first", episode_length=25),
                            window=2, proposer_config=record["wrapper"]["proposer_config"])
    from placeenv.agents import make_agent

    agent = make_agent("ppo", {"model": str(out / "model.zip")})
    base = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", test_run="night", references=refs,
                         start="first", episode_length=25)
    wobs, _ = wrapped.reset(seed=0)
    obs, info = base.reset(seed=0)
    agent.reset(info["map"], info)
    for _ in range(25):
        a, _ = model.predict(wobs, deterministic=True)
        wobs, _, done, _, winfo = wrapped.step(int(a))
        act = agent.act(obs, info)
        assert 0.0 <= float(act["confidence"]) <= 1.0
        obs, _, _, _, info = base.step(act)
        for key in ("reference", "frame", "abstain", "outcome"):
            assert winfo["decision"][key] == info["decision"][key], key
        if done:
            break

    # and from the command line
    ra = tmp_path / "ra"
    code = cli(["run-agent", "--model", str(out / "model.zip"), "maxflow", "--dataset", str(synthetic_dataset),
                "--test-run", "night", "--references", *refs, "--out", str(ra)])
    assert code == 0
    summary = json.loads((ra / "summary.json").read_text())
    assert set(summary["results"]) == {"maxflow", "ppo"} and summary["agents"]["ppo"]["model"] == str(out / "model.zip")
    with pytest.raises(SystemExit) as e:
        cli(["run-agent", "--model", str(tmp_path / "missing.zip"), "--dataset", str(synthetic_dataset)])
    assert e.value.code == 2
    with pytest.raises(ValueError, match="needs a saved model"):
        make_agent("ppo")


def test_ppo_trains_on_the_compact_observation(synthetic_dataset: Path) -> None:
    env = gym.make("PlaceMatchDiscrete-v0", dataset=synthetic_dataset, episode_length=20, compact_obs=16)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env, warn=True)
    assert not [str(w.message) for w in caught if not issubclass(w.category, DeprecationWarning)]
    full = gym.make("PlaceMatchDiscrete-v0", dataset=synthetic_dataset, episode_length=20)
    model = PPO("MlpPolicy", env, n_steps=128, batch_size=64, n_epochs=2, seed=0, device="cpu",
                policy_kwargs={"net_arch": [32]})
    # the policy reads the 16 projected numbers, not the descriptor
    assert model.policy.features_dim == 16 < full.observation_space.shape[0]
    assert model.action_space.n == full.action_space.n
    before = [p.detach().clone() for p in model.policy.parameters()]
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    assert any(not np.allclose(a.numpy(), b.detach().numpy()) for a, b in zip(before, model.policy.parameters()))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (16,) and obs.dtype == np.float32
    a, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(int(a))
    env.close()
    full.close()


def _discrete_conf(ta, dataset: Path) -> dict:
    refs = ["day", "winter"]
    return {
        **ta.confs["discrete-compact"],
        "train": [{"dataset": str(dataset), "test_run": "dusk", "references": refs}],
        "eval": [{"dataset": str(dataset), "test_run": "night", "references": refs}],
        "env": {**ta.confs["discrete-compact"]["env"], "episode_length": 32},
        "wrapper": {"kind": "discrete", "compact_obs": 8, "compact_method": "pca", "compact_seed": 0},
        "timesteps": 256, "eval_every": 128,
        "ppo": {**ta.confs["tiny"]["ppo"]},
    }


def test_discrete_compact_agent_curve_against_maxflow(synthetic_dataset: Path, tmp_path: Path) -> None:
    ta = _train_agent_module()
    conf = _discrete_conf(ta, synthetic_dataset)
    report = ta.main(json.loads(json.dumps(conf)), tmp_path / "a", progress=False)
    curve = json.loads((tmp_path / "a" / "learning_curve.json").read_text())
    name = "ds-night"
    # evaluations after the first step (one env), at 128, 256 and after learn(); each a full night traversal
    assert [x["timesteps"] for x in curve["eval"]] == [1, 128, 256, 256]
    n_night = curve["eval"][0][name]["steps"]
    assert n_night > 32 and all(x[name]["steps"] == n_night for x in curve["eval"])
    assert all(0.0 <= x[name]["r_at_1"] <= 1.0 for x in curve["eval"])
    # the max-flow line is run-agent's own maxflow score on the same held-apart run
    from placeenv.commands import run_agent

    mf = run_agent.main(["maxflow"], {**conf["env"], **conf["eval"][0], "start": "first", "episode_length": None},
                        progress=False)["maxflow"]
    assert report["maxflow"][name]["r_at_1"] == pytest.approx(mf["recall"])
    assert curve["maxflow"][name]["steps"] == n_night
    record = json.loads((tmp_path / "a" / "model.json").read_text())
    assert record["seed"] == 0 and record["wrapper"]["kind"] == "discrete" and record["observation_dim"] == 8
    assert record["actions"] == sum(gym.make("PlaceMatchDiscrete-v0", dataset=synthetic_dataset, test_run="night",
                                             references=["day", "winter"]).unwrapped.map.lengths) + 1
    assert (tmp_path / "a" / "learning_curve.png").stat().st_size > 1000
    assert "max-flow (online)" in (tmp_path / "a" / "report.md").read_text()

    # same seed, same curve
    ta.main(json.loads(json.dumps(conf)), tmp_path / "b", progress=False)
    again = json.loads((tmp_path / "b" / "learning_curve.json").read_text())
    assert again["eval"] == curve["eval"] and again["train_reward_per_step"] == curve["train_reward_per_step"]

    # run-agent's learned agent runs WindowedMatch policies: a discrete one is refused, clearly
    from placeenv.agents import make_agent

    with pytest.raises(ValueError, match="trained in the 'discrete' wrapper"):
        make_agent("ppo", {"model": str(tmp_path / "a" / "model.zip")})


def test_discrete_conf_needs_one_shared_map(synthetic_dataset: Path) -> None:
    ta = _train_agent_module()
    conf = _discrete_conf(ta, synthetic_dataset)
    other = {**conf, "eval": [{**conf["eval"][0], "references": ["day"]}]}
    with pytest.raises(ValueError, match="share one map"):
        ta.check_conf(other)
    implicit = {**conf, "eval": [{k: v for k, v in conf["eval"][0].items() if k != "references"}]}
    with pytest.raises(ValueError, match="name their references"):
        ta.check_conf(implicit)
    with pytest.raises(ValueError, match="wrapper kind"):
        ta.check_conf({**conf, "wrapper": {"kind": "tabular"}})
    ta.check_conf(conf)  # the shared map itself is fine
