#!/usr/bin/env python
"""Train a policy (SB3 PPO) for PlaceMatch-v0 and measure it on held-apart scenarios.

The policy acts in :class:`placeenv.wrappers.WindowedMatch`: it sees the test frame's
descriptor plus the online max-flow agent's proposal and its features
(:data:`placeenv.wrappers.PROPOSAL_FEATURES`), and answers an offset in ``[-w, w]``
frames around the proposal or abstains. The reward is the env's (+1 within tolerance,
-1 wrong, 0 abstain), so the policy's main job is to learn *when to abstain*.

The actions do not change what is seen next (the test run plays on whatever the agent
answers): the task is a contextual bandit, so PPO runs with ``gamma = 0`` (each step's
advantage is its own reward minus the value), which learns much faster than the default
0.99 that spreads credit over unrelated later frames.

Training scenarios and held-apart evaluation scenarios are different seeds of a preset
(``confs``). Evaluation plays one full traversal of each held-apart test run with
``placematch run-agent``'s machinery for the trained policy, maxflow, nearest, random and
oracle, and reports precision, recall, PR AUC and max-flow's own precision at the
policy's recall (its PR curve thresholded on its confidence: the fair comparison for an
agent that abstains). Writes into ``--out``:

- ``model.zip`` (SB3) and ``model.json`` (how it was trained: conf, seed, wrapper,
  the proposer's full configuration, package versions), loadable with
  ``placematch run-agent --model OUT/model.zip``;
- ``learning_curve.png`` / ``learning_curve.json``: training reward per step and the
  held-apart precision / recall / reward per step during training;
- ``eval/<scenario>/`` run-agent outputs (summary.json, per-step CSVs, pr_curves.png);
- ``report.json`` and ``report.md`` (the table).

With ``wrapper.kind = "discrete"`` (conf ``discrete-compact``) the policy acts in
``PlaceMatchDiscrete-v0`` instead: one action per map frame plus abstain, on the
compact observation (:class:`placeenv.wrappers.CompactObservation`, ``compact_obs``
dimensions). Its actions name map frames, so every source of such a conf shares one map
(the same references of the same scenario or dataset) and the held-apart episodes are
another *test run* over it. Every ``eval_every`` steps it plays each held-apart test run
once, start to end, under :class:`placeenv.scoring.LocalisationScore`; the curve is that
R@1 (correct top answers / frames with a true match) and precision against the online
max-flow agent's on the same runs (``placematch run-agent maxflow``). Writes
``model.zip``, ``model.json`` (seed and the whole conf), ``learning_curve.png`` /
``learning_curve.json`` and ``report.json`` / ``report.md``; ``run-agent --model`` does
not run such a policy (it runs WindowedMatch policies).

    make setup-rl    # once: the [rl] extra in its own .venv-rl (see the Makefile)
    .venv-rl/bin/python scripts/train_agent.py --conf demo --out runs/train_agent
    .venv-rl/bin/python scripts/train_agent.py --conf discrete-compact --out runs/discrete
"""
from __future__ import annotations

import os
import sys

# small products on a shared machine: BLAS / torch threads only add synchronisation (only
# before numpy loads: afterwards it would change nothing here and leak into child processes)
if "numpy" not in sys.modules:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import copy
import math
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: named configurations. ``train`` / ``eval``: env sources (PlaceMatch-v0 keyword
#: arguments); ``ppo``: SB3 PPO keyword arguments.
confs: dict[str, dict[str, Any]] = {
    "demo": {
        "train": [{"scenario": "demo", "scenario_seed": 0}, {"scenario": "demo", "scenario_seed": 2}],
        "eval": [{"scenario": "demo", "scenario_seed": 1}, {"scenario": "demo", "scenario_seed": 3}],
        "env": {"obs_type": "descriptor", "start": "random", "episode_length": 64, "tolerance_m": 10.0},
        "wrapper": {"window": 3, "proposer": "maxflow", "proposer_config": {}},
        "timesteps": 40_000,
        "eval_every": 4_000,
        "seed": 0,
        "ppo": {"n_steps": 512, "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4, "gamma": 0.0,
                "gae_lambda": 1.0, "ent_coef": 0.01, "policy_kwargs": {"net_arch": [64, 64]}},
    },
    # a wrong answer costs 3: answering pays only when P(correct) > 0.75, so the policy
    # has a reason to abstain (with -1 it pays above 0.5, which max-flow's answers mostly are)
    "demo-cautious": {
        "train": [{"scenario": "demo", "scenario_seed": 0}, {"scenario": "demo", "scenario_seed": 2}],
        "eval": [{"scenario": "demo", "scenario_seed": 1}, {"scenario": "demo", "scenario_seed": 3}],
        "env": {"obs_type": "descriptor", "start": "random", "episode_length": 64, "tolerance_m": 10.0, "reward_wrong": -3.0},
        "wrapper": {"window": 3, "proposer": "maxflow", "proposer_config": {}},
        "timesteps": 40_000,
        "eval_every": 4_000,
        "seed": 0,
        "ppo": {"n_steps": 512, "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4, "gamma": 0.0,
                "gae_lambda": 1.0, "ent_coef": 0.01, "policy_kwargs": {"net_arch": [64, 64]}},
    },
    # as demo-cautious with 5x the entropy bonus: there P(abstain) collapsed to 0.001
    # everywhere early on (answering pays on average) and never came back
    "demo-cautious-explore": {
        "train": [{"scenario": "demo", "scenario_seed": 0}, {"scenario": "demo", "scenario_seed": 2}],
        "eval": [{"scenario": "demo", "scenario_seed": 1}, {"scenario": "demo", "scenario_seed": 3}],
        "env": {"obs_type": "descriptor", "start": "random", "episode_length": 64, "tolerance_m": 10.0, "reward_wrong": -3.0},
        "wrapper": {"window": 3, "proposer": "maxflow", "proposer_config": {}},
        "timesteps": 40_000,
        "eval_every": 4_000,
        "seed": 0,
        "ppo": {"n_steps": 512, "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4, "gamma": 0.0,
                "gae_lambda": 1.0, "ent_coef": 0.05, "policy_kwargs": {"net_arch": [64, 64]}},
    },
    # seconds: for tests and a first look
    "tiny": {
        "train": [{"scenario": "demo", "scenario_seed": 0}],
        "eval": [{"scenario": "demo", "scenario_seed": 1}],
        "env": {"obs_type": "descriptor", "start": "random", "episode_length": 32, "tolerance_m": 10.0},
        "wrapper": {"window": 2, "proposer": "maxflow", "proposer_config": {}},
        "timesteps": 512,
        "eval_every": 256,
        "seed": 0,
        "ppo": {"n_steps": 128, "batch_size": 64, "n_epochs": 2, "learning_rate": 3e-4, "gamma": 0.0,
                "gae_lambda": 1.0, "policy_kwargs": {"net_arch": [32]}},
    },
    # issue 26 item 10: PPO in PlaceMatchDiscrete-v0 (an action per map frame, + abstain) on
    # the compact observation. The map is the day run alone; the policy trains on the dusk
    # and winter runs over it and is scored on the night run, which it never sees. The
    # compact observation is the map's PCA (64 directions): fitted on the references the
    # agent is allowed to know, deterministic, and it keeps the directions the map's own
    # frames differ along, which is what telling places apart needs.
    "discrete-compact": {
        "train": [{"scenario": "demo", "scenario_seed": 0, "test_run": "dusk", "references": ["day"]},
                  {"scenario": "demo", "scenario_seed": 0, "test_run": "winter", "references": ["day"]}],
        "eval": [{"scenario": "demo", "scenario_seed": 0, "test_run": "night", "references": ["day"]}],
        # a wrong answer costs what abstaining does (0): with the env's -1, at 190 actions a
        # first policy is wrong ~95 % of the time and PPO settled on abstaining everywhere
        # (R@1 0 from 25k steps to 600k, seed 0); the curve's measure is R@1, which this rewards
        "env": {"obs_type": "descriptor", "start": "random", "episode_length": 64, "tolerance_m": 10.0,
                "reward_wrong": 0.0},
        "wrapper": {"kind": "discrete", "compact_obs": 64, "compact_method": "pca", "compact_seed": 0},
        # ~10 minutes on the 2-core machine at ~1,000 steps/s
        "timesteps": 600_000,
        "eval_every": 25_000,
        "seed": 0,
        # the bench_sb3 recommended rollout / minibatch sizes; gamma 0: a contextual bandit
        "ppo": {"n_steps": 512, "batch_size": 256, "n_epochs": 5, "learning_rate": 3e-4, "gamma": 0.0,
                "gae_lambda": 1.0, "ent_coef": 0.01, "policy_kwargs": {"net_arch": [64, 64]}},
    },
}
#: agents the policy is measured against
BASELINES = ("maxflow", "nearest", "random", "oracle")
CONF_KEYS = {"train", "eval", "env", "wrapper", "timesteps", "eval_every", "seed", "ppo"}
#: what the policy acts in: ``windowed`` (WindowedMatch around max-flow's proposal, the
#: default) or ``discrete`` (DiscreteMatch, optionally on CompactObservation)
WRAPPER_KINDS = ("windowed", "discrete")


def wrapper_kind(conf: Mapping[str, Any]) -> str:
    return conf["wrapper"].get("kind", "windowed")


def check_conf(conf: Mapping[str, Any]) -> None:
    """Every key and value that can be checked cheaply, before any work."""
    unknown = set(conf) - CONF_KEYS
    missing = CONF_KEYS - set(conf)
    if unknown or missing:
        raise ValueError(f"configuration: unknown key(s) {sorted(unknown)}, missing {sorted(missing)}")
    for key in ("timesteps", "eval_every", "seed"):
        v = conf[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < (0 if key == "seed" else 1):
            raise ValueError(f"configuration {key} must be a positive integer, got {v!r}")
    for key in ("train", "eval"):
        if not conf[key] or not all(isinstance(s, Mapping) for s in conf[key]):
            raise ValueError(f"configuration {key} must be a non-empty list of env sources, got {conf[key]!r}")
    overlap = [s for s in conf["eval"] if s in conf["train"]]
    if overlap:
        raise ValueError(f"evaluation scenarios {overlap} are also training scenarios: they must be held apart")
    if conf["env"].get("obs_type", "descriptor") != "descriptor":
        raise ValueError("the learned agent is trained on descriptor observations (env obs_type must be 'descriptor')")
    kind = wrapper_kind(conf)
    if kind not in WRAPPER_KINDS:
        raise ValueError(f"configuration wrapper kind {kind!r} must be one of {WRAPPER_KINDS}")
    if kind == "discrete":
        from placeenv.wrappers import COMPACT_METHODS

        w = conf["wrapper"]
        unknown = set(w) - {"kind", "compact_obs", "compact_method", "compact_seed"}
        if unknown:
            raise ValueError(f"configuration wrapper: unknown key(s) {sorted(unknown)} for kind 'discrete'")
        dim = w.get("compact_obs")
        if dim is not None and (isinstance(dim, bool) or not isinstance(dim, int) or dim < 1):
            raise ValueError(f"configuration wrapper compact_obs must be a positive integer or None, got {dim!r}")
        if w.get("compact_method", "random") not in COMPACT_METHODS:
            raise ValueError(f"configuration wrapper compact_method must be one of {COMPACT_METHODS}")
        # an action names a map frame: it means the same only if every source has the same map
        maps = [{k: v for k, v in s.items() if k != "test_run"} for s in (*conf["train"], *conf["eval"])]
        if any("references" not in m for m in maps):
            raise ValueError("a discrete policy's sources must name their references (the default, every run "
                             "but the test run, differs from one test run to the next, and so do the actions)")
        if any(m != maps[0] for m in maps[1:]):
            raise ValueError(f"a discrete policy's sources must share one map (same data, same references), got {maps}")


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("stable-baselines3", "torch", "gymnasium", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = "absent"
    return out


def _source_name(source: Mapping[str, Any]) -> str:
    if source.get("dataset"):
        return Path(source["dataset"]).name
    return f"{source.get('scenario', 'demo')}-seed{source.get('scenario_seed', 0)}"


def make_env(source: Mapping[str, Any], conf: Mapping[str, Any], *, monitor: bool = False) -> Any:
    """One training env: PlaceMatch-v0 on ``source`` in the conf's wrapper (and SB3's Monitor)."""
    from placeenv.env import PlaceMatchEnv
    from placeenv.wrappers import CompactObservation, DiscreteMatch, WindowedMatch

    w = conf["wrapper"]
    base = PlaceMatchEnv(config={**conf["env"], **source, "progress": False})
    env: Any
    if wrapper_kind(conf) == "discrete":
        env = DiscreteMatch(base)
        if w.get("compact_obs") is not None:
            env = CompactObservation(env, w["compact_obs"], w.get("compact_method", "random"), w.get("compact_seed", 0))
    else:
        env = WindowedMatch(base, w["window"], w["proposer"], w["proposer_config"])
    if monitor:
        from stable_baselines3.common.monitor import Monitor

        env = Monitor(env)
    return env


def evaluate_policy_online(model: Any, env: Any) -> dict[str, float]:
    """One full traversal (start at frame 0) of ``env`` with the policy's most probable actions."""
    obs, _ = env.reset(seed=0, options={"start": 0})
    rows = []
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, reward, terminated, truncated, info = env.step(int(action))
        d = info["decision"]
        rows.append((d["outcome"], d["has_match"], reward))
        if terminated or truncated:
            break
    tp = sum(o == "TP" for o, _, _ in rows)
    fp = sum(o == "FP" for o, _, _ in rows)
    matchable = sum(h for _, h, _ in rows)
    return {"precision": tp / (tp + fp) if tp + fp else math.nan, "recall": tp / matchable if matchable else math.nan,
            "reward": float(sum(r for _, _, r in rows)), "answered": (tp + fp) / len(rows)}


def evaluate_localisation(model: Any, env: Any) -> dict[str, float]:
    """One full traversal (start at frame 0) of ``env`` with the policy's most probable
    actions, scored by :class:`~placeenv.scoring.LocalisationScore`: R@1 (its recall: correct
    top answers over frames that have a true match), precision, share answered, reward."""
    from placeenv.scoring import LocalisationScore

    scored = LocalisationScore(env)
    obs, _ = scored.reset(seed=0, options={"start": 0})
    while True:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = scored.step(int(action))
        if terminated or truncated:
            break
    s = info["localisation"]
    return {"r_at_1": s["recall"], "precision": s["precision"], "answered": s["answered"] / s["steps"],
            "reward": s["reward"], "steps": s["steps"]}


def precision_at_recall(pr_curve: Mapping[str, Sequence[float]], recall: float) -> float:
    """The best precision a PR curve reaches at ``recall`` or more (NaN if it never does)."""
    best = [p for p, r in zip(pr_curve["precision"], pr_curve["recall"]) if r >= recall - 1e-12]
    return max(best) if best else math.nan


def _training_panels(curve: Mapping[str, Any]) -> tuple[Any, Any, Any]:
    """A two-panel figure with the training episodes' reward per step (and its running mean)
    drawn on the left; the right panel is the caller's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    t, r = np.asarray(curve["train_steps"], float), np.asarray(curve["train_reward_per_step"], float)
    if len(t):
        ax1.plot(t, r, ".", alpha=0.3, label="training episodes")
        k = max(1, len(r) // 20)
        ax1.plot(t[k - 1:], np.convolve(r, np.ones(k) / k, mode="valid"), label=f"mean of {k}")
    return fig, ax1, ax2


def plot_learning_curve(curve: Mapping[str, Any], path: Path, baselines: Mapping[str, float], title: str) -> Path:
    import numpy as np

    from aligner.atomic import save_figure

    fig, ax1, ax2 = _training_panels(curve)
    ax1.axhline(baselines.get("maxflow_train_reward_per_step", math.nan), color="k", ls="--", label="max-flow proposal as is")
    ax1.set(xlabel="timesteps", ylabel="reward per step", title="training (reward per step)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    e = curve["eval"]
    steps = [x["timesteps"] for x in e]
    for key, style in (("precision", "o-"), ("recall", "s-"), ("answered", "^-")):
        ax2.plot(steps, [x[key] for x in e], style, label=f"policy {key}")
    ax2.axhline(baselines.get("maxflow_precision", math.nan), color="k", ls="--", label="max-flow precision (answers all)")
    ax2.set(xlabel="timesteps", ylabel="share", ylim=(0, 1.02), title="held-apart scenario (first one)")
    ax2.legend(fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=fig.dpi)


def train(conf: dict[str, Any], evaluate: Callable[[Any], dict[str, float]], *,
          progress: bool = True) -> tuple[Any, dict[str, Any], float]:
    """PPO on the conf's training sources (one env each, seeded); ``evaluate(model)`` at
    timestep 0, every ``eval_every`` and at the end. Returns the model, the curve
    (training episodes' reward per step, the evaluations) and the training seconds."""
    from placeenv.agents.learned import load_sb3

    PPO = load_sb3("ppo")
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv
    from tqdm import tqdm

    # one env steps on one core and the policy's small products on the other: more torch
    # threads only contend with the env (scripts/bench_sb3.py)
    torch.set_num_threads(1)
    seed = conf["seed"]
    vec = DummyVecEnv([lambda s=s: make_env(s, conf, monitor=True) for s in conf["train"]])
    vec.seed(seed)
    model = PPO("MlpPolicy", vec, seed=seed, device="cpu", verbose=0, **copy.deepcopy(conf["ppo"]))

    curve: dict[str, Any] = {"train_steps": [], "train_reward_per_step": [], "eval": []}

    class Progress(BaseCallback):
        """tqdm over timesteps; training episode rewards; a held-apart evaluation every eval_every."""

        def _on_training_start(self) -> None:
            # PPO collects whole rollouts: it stops at the first multiple of n_steps * n_envs
            rollout = self.model.n_steps * self.training_env.num_envs
            self.bar = tqdm(total=-(-conf["timesteps"] // rollout) * rollout, desc="train PPO", unit="step", disable=not progress)
            self.next_eval = 0

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            for info in self.locals.get("infos", []):
                ep = info.get("episode")
                if ep:
                    curve["train_steps"].append(self.num_timesteps)
                    curve["train_reward_per_step"].append(ep["r"] / ep["l"])
            if self.num_timesteps >= self.next_eval:
                curve["eval"].append({"timesteps": self.num_timesteps, **evaluate(self.model)})
                self.next_eval += conf["eval_every"]
            return True

        def _on_training_end(self) -> None:
            self.bar.close()

    t0 = time.perf_counter()
    model.learn(total_timesteps=conf["timesteps"], callback=Progress())
    train_s = time.perf_counter() - t0
    curve["eval"].append({"timesteps": model.num_timesteps, **evaluate(model)})
    vec.close()
    return model, curve, train_s


def main(conf: dict[str, Any], out: Path, *, progress: bool = True) -> dict[str, Any]:
    """Train, save and evaluate; returns the report (also written to ``out``)."""
    check_conf(conf)
    from placeenv.agents.learned import load_sb3, sidecar_path

    load_sb3("ppo")  # the [rl] extra is checked before any work
    if wrapper_kind(conf) == "discrete":
        return main_discrete(conf, out, progress=progress)
    import numpy as np

    from aligner.atomic import atomic_path, jsonable, write_json_atomic, write_text_atomic
    from placeenv.commands import run_agent
    from placeenv.wrappers import Proposer

    out = Path(out)
    # the proposer's full configuration is recorded, so a later change of max-flow's
    # defaults cannot silently change what a saved policy sees
    proposer = Proposer(conf["wrapper"]["proposer"], conf["wrapper"]["proposer_config"])
    conf["wrapper"]["proposer_config"] = dict(proposer.agent.config)
    seed = conf["seed"]

    eval_env = make_env({**conf["eval"][0]}, {**conf, "env": {**conf["env"], "episode_length": None}})
    model, curve, train_s = train(conf, lambda m: evaluate_policy_online(m, eval_env), progress=progress)
    eval_env.close()

    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "model.zip") as tmp:
        model.save(str(tmp))
        # SB3 appends .zip to a name without it; ours already ends in .zip
    record = {"algorithm": "ppo", "conf": conf, "wrapper": conf["wrapper"], "seed": seed, "versions": _versions(),
              "timesteps": int(model.num_timesteps), "train_seconds": train_s,
              "train_steps_per_s": model.num_timesteps / train_s}
    write_json_atomic(sidecar_path(out / "model.zip"), jsonable(record))

    # held-apart evaluation: full traversals, the policy against the baselines
    results: dict[str, Any] = {}
    for source in conf["eval"]:
        name = _source_name(source)
        env_kwargs = {**conf["env"], **source, "start": "first", "episode_length": None}
        res = run_agent.main([*BASELINES, "ppo"], env_kwargs, episodes=1, seed=0,
                             agent_configs={"ppo": {"model": str(out / "model.zip")}}, out=out / "eval" / name, progress=False)
        ppo = res["ppo"]
        mf = res["maxflow"]
        results[name] = {
            agent: {k: r.get(k) for k in ("precision", "recall", "auc", "answered", "steps", "reward")} for agent, r in res.items()
        }
        results[name]["maxflow_precision_at_ppo_recall"] = precision_at_recall(mf["pr_curve"], ppo["recall"])
        results[name]["ppo_precision_at_ppo_recall"] = ppo["precision"]

    # what the proposal alone earns per step on the training scenarios (the curve's reference line)
    mf_reward = []
    for source in conf["train"]:
        res = run_agent.main(["maxflow"], {**conf["env"], **source, "start": "first", "episode_length": None},
                             progress=False)
        mf_reward.append(res["maxflow"]["reward"] / res["maxflow"]["steps"])
    first = results[_source_name(conf["eval"][0])]
    plot_learning_curve(curve, out / "learning_curve.png",
                        {"maxflow_train_reward_per_step": float(np.mean(mf_reward)), "maxflow_precision": first["maxflow"]["precision"]},
                        f"PPO in WindowedMatch (w={conf['wrapper']['window']}), seed {seed}")
    write_json_atomic(out / "learning_curve.json", jsonable(curve))
    report = {"record": record, "results": results, "maxflow_train_reward_per_step": float(np.mean(mf_reward))}
    write_json_atomic(out / "report.json", jsonable(report))
    write_text_atomic(out / "report.md", markdown_report(report))
    return report


def maxflow_scores(conf: Mapping[str, Any]) -> dict[str, dict[str, float]]:
    """The online max-flow agent's R@1 and precision on each held-apart source (one full
    traversal, ``placematch run-agent maxflow``'s machinery), by source name."""
    from placeenv.commands import run_agent

    out = {}
    for source in conf["eval"]:
        res = run_agent.main(["maxflow"], {**conf["env"], **source, "start": "first", "episode_length": None},
                             progress=False)["maxflow"]
        out[_run_name(source)] = {"r_at_1": res["recall"], "precision": res["precision"],
                                     "answered": res["answered"] / res["steps"], "steps": res["steps"]}
    return out


def _run_name(source: Mapping[str, Any]) -> str:
    """A discrete conf's sources share a map: a held-apart one is named by its test run too."""
    return f"{_source_name(source)}-{source['test_run']}" if source.get("test_run") else _source_name(source)


def plot_localisation_curve(curve: Mapping[str, Any], maxflow: Mapping[str, Mapping[str, float]], path: Path,
                            title: str) -> Path:
    """Training reward per step (left); held-apart R@1 and precision per evaluation against
    max-flow's on the same runs (right, dashed)."""
    import numpy as np

    from aligner.atomic import save_figure

    fig, ax1, ax2 = _training_panels(curve)
    ax1.set(xlabel="timesteps", ylabel="reward per step", title="training runs (reward per step)")
    ax1.legend(fontsize=8)
    ax1.grid(alpha=0.3)
    for i, (name, mf) in enumerate(maxflow.items()):
        e = [x[name] for x in curve["eval"]]
        steps = [x["timesteps"] for x in curve["eval"]]
        colour = f"C{i}"
        ax2.plot(steps, [x["r_at_1"] for x in e], "o-", color=colour, label=f"PPO R@1, {name}")
        ax2.plot(steps, [x["precision"] for x in e], "^:", color=colour, alpha=0.6, label=f"PPO precision, {name}")
        ax2.axhline(mf["r_at_1"], color=colour, ls="--", label=f"max-flow R@1 {mf['r_at_1']:.3f}, {name}")
    ax2.set(xlabel="timesteps", ylabel="share", ylim=(0, 1.02), title="held-apart test run(s), LocalisationScore")
    ax2.legend(fontsize=7)
    ax2.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, path, dpi=fig.dpi)


def main_discrete(conf: dict[str, Any], out: Path, *, progress: bool = True) -> dict[str, Any]:
    """:func:`main` for ``wrapper.kind = "discrete"``: train, save, the curve against max-flow."""
    from aligner.atomic import atomic_path, jsonable, write_json_atomic, write_text_atomic
    from placeenv.agents.learned import sidecar_path

    out = Path(out)
    full = {**conf, "env": {**conf["env"], "episode_length": None}}
    eval_envs = {_run_name(s): make_env(s, full) for s in conf["eval"]}
    train_map = make_env(conf["train"][0], conf).unwrapped.map
    for name, e in eval_envs.items():
        # the check_conf rule, made sure of: the held-apart run's actions mean the same frames
        if list(e.unwrapped.map.lengths) != list(train_map.lengths):
            raise ValueError(f"held-apart source {name} has map lengths {e.unwrapped.map.lengths}, "
                             f"training has {train_map.lengths}")
    mf = maxflow_scores(conf)
    model, curve, train_s = train(conf, lambda m: {n: evaluate_localisation(m, e) for n, e in eval_envs.items()},
                                  progress=progress)
    for e in eval_envs.values():
        e.close()

    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "model.zip") as tmp:
        model.save(str(tmp))
    record = {"algorithm": "ppo", "conf": conf, "wrapper": conf["wrapper"], "seed": conf["seed"], "versions": _versions(),
              "timesteps": int(model.num_timesteps), "train_seconds": train_s,
              "train_steps_per_s": model.num_timesteps / train_s, "actions": int(model.action_space.n),
              "observation_dim": int(model.observation_space.shape[0])}
    write_json_atomic(sidecar_path(out / "model.zip"), jsonable(record))
    title = (f"PPO in PlaceMatchDiscrete-v0 ({record['actions']} actions, compact_obs={conf['wrapper'].get('compact_obs')} "
             f"{conf['wrapper'].get('compact_method', 'random')}), seed {conf['seed']}")
    plot_localisation_curve(curve, mf, out / "learning_curve.png", title)
    write_json_atomic(out / "learning_curve.json", jsonable({**curve, "maxflow": mf}))
    report = {"record": record, "maxflow": mf, "final": curve["eval"][-1],
              "best": {n: max(x[n]["r_at_1"] for x in curve["eval"]) for n in mf}}
    write_json_atomic(out / "report.json", jsonable(report))
    write_text_atomic(out / "report.md", markdown_report_discrete(report, curve))
    return report


def markdown_report_discrete(report: Mapping[str, Any], curve: Mapping[str, Any]) -> str:
    """The curve as a Markdown table: one row per evaluation, max-flow's line last."""
    names = list(report["maxflow"])
    head = " | ".join(f"{n} R@1 | {n} precision" for n in names)
    lines = [f"| timesteps | {head} |", "|---:|" + "---:|" * (2 * len(names))]
    for x in curve["eval"]:
        lines.append(f"| {x['timesteps']} | " + " | ".join(f"{x[n]['r_at_1']:.3f} | {x[n]['precision']:.3f}" for n in names) + " |")
    lines.append("| max-flow (online) | " + " | ".join(
        f"{report['maxflow'][n]['r_at_1']:.3f} | {report['maxflow'][n]['precision']:.3f}" for n in names) + " |")
    rec = report["record"]
    lines.append("")
    lines.append(f"{rec['timesteps']} timesteps in {rec['train_seconds']:.0f} s ({rec['train_steps_per_s']:.0f} steps/s), "
                 f"seed {rec['seed']}, {rec['actions']} actions, {rec['observation_dim']}-dim observations.")
    return "\n".join(lines) + "\n"


def markdown_report(report: Mapping[str, Any]) -> str:
    """The results as a Markdown table (one row per scenario and agent)."""
    def f(v: Any) -> str:
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"

    lines = ["| held-apart scenario | agent | precision | recall | PR AUC | answered | reward |", "|---|---|---:|---:|---:|---:|---:|"]
    for scen, res in report["results"].items():
        for agent in ("ppo", *BASELINES):
            r = res[agent]
            answered = r["answered"] / r["steps"] if r.get("answered") is not None else None
            lines.append(f"| {scen} | {agent} | {f(r['precision'])} | {f(r['recall'])} | {f(r.get('auc'))} | {f(answered)} | {r['reward']:.0f} |")
    lines.append("")
    lines.append("| held-apart scenario | PPO precision | max-flow precision at PPO's recall (thresholding its confidence) |")
    lines.append("|---|---:|---:|")
    for scen, res in report["results"].items():
        lines.append(f"| {scen} | {f(res['ppo_precision_at_ppo_recall'])} | {f(res['maxflow_precision_at_ppo_recall'])} |")
    rec = report["record"]
    lines.append("")
    lines.append(f"{rec['timesteps']} timesteps in {rec['train_seconds']:.0f} s ({rec['train_steps_per_s']:.0f} steps/s), seed {rec['seed']}.")
    return "\n".join(lines) + "\n"


def cli(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--conf", default="demo", help=f"named configuration: {', '.join(confs)} (default demo)")
    p.add_argument("--out", type=Path, default=Path("runs/train_agent"), help="output folder (default runs/train_agent)")
    p.add_argument("--timesteps", type=int, default=None, help="override the configuration's timesteps")
    p.add_argument("--seed", type=int, default=None, help="override the configuration's seed")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.conf not in confs:
        p.error(f"--conf {args.conf!r}: unknown configuration; choose from {', '.join(confs)}")
    conf = copy.deepcopy(confs[args.conf])
    if args.timesteps is not None:
        conf["timesteps"] = args.timesteps
    if args.seed is not None:
        conf["seed"] = args.seed
    try:
        report = main(conf, args.out, progress=not args.quiet)
    except (ImportError, OSError, ValueError) as e:
        print(f"{Path(sys.argv[0]).name}: error: {e}", file=sys.stderr)
        return 2
    print((args.out / "report.md").read_text())
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(cli())
