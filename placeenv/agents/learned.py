"""A policy trained with Stable-Baselines3 (``scripts/train_agent.py``), run as an agent.

Needs the optional extra: ``pip install -e '.[rl]'``.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ..env import ReferenceMap
from .base import Agent

#: SB3 algorithms a saved model may come from (name in the sidecar JSON -> class name)
ALGORITHMS = {"ppo": "PPO", "a2c": "A2C", "dqn": "DQN"}


class MissingExtraError(ImportError, ValueError):
    """stable-baselines3 / torch are not installed (a ValueError too, so the CLI exits 2 with it)."""


def sidecar_path(model: Path) -> Path:
    """The JSON saved beside ``model.zip``: the wrapper it was trained in, seed and config."""
    return model.with_suffix(".json")


def load_sb3(algorithm: str) -> Any:
    """The SB3 algorithm class; a clear error when the [rl] extra is not installed."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"algorithm {algorithm!r} must be one of {sorted(ALGORITHMS)}")
    try:
        import stable_baselines3
    except ImportError as e:
        raise MissingExtraError(f"the learned agent needs stable-baselines3 and torch: pip install -e '.[rl]' ({e})") from e
    return getattr(stable_baselines3, ALGORITHMS[algorithm])


def training_record(model: Path) -> dict[str, Any]:
    """How ``model`` was trained: its sidecar JSON, or for a plain SB3 zip (no sidecar) the
    defaults of ``PlaceMatchWindowed-v0``: PPO in :class:`~placeenv.wrappers.WindowedMatch`
    around the default max-flow proposer, the window read from the model's action space
    (``wrapper["window"]`` is then None until the model is loaded)."""
    side = sidecar_path(model)
    if not side.is_file():
        return {"algorithm": "ppo", "wrapper": {"window": None, "proposer": "maxflow", "proposer_config": {}},
                "sidecar": None}
    try:
        record = json.loads(side.read_text())
        kind = record["wrapper"].get("kind", "windowed")
        if kind == "windowed":
            record["wrapper"]["proposer"]  # noqa: B018  (a record names its proposer)
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise ValueError(f"agent 'ppo': {side} is not a training record ({e})") from e
    if kind != "windowed":
        # a PlaceMatchDiscrete-v0 policy (train_agent.py --conf discrete-compact) answers map
        # frames by index on its own projection: not the WindowedMatch policy this agent runs
        raise ValueError(f"agent 'ppo': {model} was trained in the {kind!r} wrapper; run-agent runs WindowedMatch "
                         "policies only (score a discrete policy with scripts/train_agent.py's evaluation)")
    return record


class LearnedAgent(Agent):
    """A policy trained in :class:`~placeenv.wrappers.WindowedMatch` (descriptor observations).

    It sees what it was trained on: the frame's descriptor plus the proposal's features
    from the same :class:`~placeenv.wrappers.Proposer` (the online max-flow agent, with
    the configuration recorded at training). Its answer is the most probable offset
    around the proposal; it abstains when "abstain" is the most probable action (still
    naming that answer as the guess). Confidence = 1 - P(abstain), which the PR curve
    sweeps.

    Config: ``model`` (path of the saved ``.zip``; its sidecar ``.json`` written by
    ``scripts/train_agent.py`` says how it was trained; a plain SB3 zip without one is
    taken as PPO on ``PlaceMatchWindowed-v0``'s defaults, see :func:`training_record`), ``deterministic`` (True: the
    most probable action; False: sampled, seeded by ``seed``).
    """

    name = "ppo"
    requires_obs = "descriptor"

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        return {"model": None, "deterministic": True, "seed": 0}

    def __init__(self, config: dict[str, Any] | None = None) -> None:
        super().__init__(config)
        if self.config["model"] is None:
            raise ValueError("agent 'ppo': needs a saved model (run-agent --model PATH.zip, or ppo.model=PATH)")
        path = Path(self.config["model"])
        if path.suffix != ".zip":
            path = path.with_suffix(".zip")
        if not path.is_file():
            raise ValueError(f"agent 'ppo': model {path} does not exist")
        self.trained = training_record(path)
        wrapper = self.trained["wrapper"]
        cls = load_sb3(self.trained.get("algorithm", "ppo"))
        self._proposer_args = (wrapper["proposer"], wrapper.get("proposer_config") or {})
        self.model = cls.load(str(path), device="cpu")
        n_actions = getattr(self.model.action_space, "n", None)
        if wrapper.get("window") is None:
            # a plain SB3 zip: WindowedMatch's Discrete(2w + 2) says w
            if n_actions is None or int(n_actions) < 2 or int(n_actions) % 2:
                raise ValueError(f"agent 'ppo': model {path} has action space {self.model.action_space}, not "
                                 "WindowedMatch's Discrete(2w + 2); save its model.json beside it")
            wrapper["window"] = (int(n_actions) - 2) // 2
        self.window = int(wrapper["window"])
        if n_actions is not None and int(n_actions) != 2 * self.window + 2:
            raise ValueError(f"agent 'ppo': model {path} has {n_actions} actions, its record says window "
                             f"{self.window} ({2 * self.window + 2} actions)")
        self._rng = np.random.default_rng(self.config["seed"])

    def reset(self, map_info: ReferenceMap, info: dict[str, Any] | None = None) -> None:
        from ..wrappers import Proposer

        super().reset(map_info, info)
        self.proposer = Proposer(*self._proposer_args)
        self.proposer.reset(map_info, info)
        expected = self.model.observation_space.shape[0]
        got = map_info.descriptor_dim + self.proposer.num_features(len(map_info))
        if got != expected:
            raise ValueError(f"agent 'ppo': the model was trained on {expected}-dim observations, this map gives {got} "
                             f"(descriptor {map_info.descriptor} D={map_info.descriptor_dim}, {len(map_info)} references)")

    def probabilities(self, x: np.ndarray) -> np.ndarray:
        """The policy's action probabilities for one wrapped observation."""
        import torch

        policy = self.model.policy
        obs, _ = policy.obs_to_tensor(x)
        with torch.no_grad():
            return policy.get_distribution(obs).distribution.probs[0].cpu().numpy().astype(np.float64)

    def act(self, obs: np.ndarray, info: dict[str, Any]) -> dict[str, Any]:
        from ..wrappers import offset_action

        desc = self.describe(obs)
        ref, frame, feats = self.proposer(desc, info)
        p = self.probabilities(np.concatenate([desc, feats]))
        abstain = 2 * self.window + 1
        if self.config["deterministic"]:
            a = int(np.argmax(p))
        else:
            a = int(self._rng.choice(len(p), p=p / p.sum()))
        guess = int(np.argmax(p[:abstain])) if a == abstain else a
        m = self.map.lengths[ref]
        action = offset_action(ref, frame, guess, self.window, m, 1.0 - float(p[abstain]))
        action["abstain"] = int(a == abstain)
        return action
