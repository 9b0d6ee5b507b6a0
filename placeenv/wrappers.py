"""Wrappers for PlaceMatch-v0: scoring, and discrete action spaces for Stable-Baselines3.

- :class:`LocalisationScore`: precision, recall, errors and the PR curve per episode
  (it and its figures live in :mod:`placeenv.scoring`, re-exported here).
- :class:`DiscreteMatch`: ``Discrete(sum m_i + 1)``, every map frame plus abstain.
- :class:`WindowedMatch`: ``Discrete(2w + 2)``, an offset in ``[-w, w]`` frames around a
  proposal (the online max-flow agent's answer by default) plus abstain, and the
  proposal's features appended to the observation; the action space stays small on
  long maps.
- :class:`CompactObservation`: the descriptor part of the observation projected onto
  ``dim`` fixed directions (seeded random projection or the map's PCA), so a policy's
  input is tens of numbers, not thousands (``gym.make("PlaceMatchDiscrete-v0",
  compact_obs=64)``).

Both discrete wrappers keep to the spaces SB3 supports (``Discrete`` actions; a flat
``Box`` or a ``Dict`` of ``Box`` observations), and are registered as
``PlaceMatchDiscrete-v0`` and ``PlaceMatchWindowed-v0`` (descriptor observations by
default), so ``PPO("MlpPolicy", gym.make("PlaceMatchWindowed-v0"))`` needs no user code.
"""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .scoring import LOG_FIELDS, WITHIN_M, LocalisationScore, pr_summary, summarise, write_log_csv


# --------------------------------------------------------------------------- discrete actions


def _base(env: gym.Env) -> Any:
    base = env.unwrapped
    if not hasattr(base, "map") or not hasattr(base, "action_space") or type(base.action_space).__name__ != "MatchSpace":
        raise TypeError(f"this wrapper needs a PlaceMatch-v0 environment, got {type(base).__name__}")
    return base


def _check_discrete(action: Any, n: int) -> int:
    a = np.asarray(action)
    if a.shape not in ((), (1,)) or a.dtype.kind not in "iu":
        raise ValueError(f"action must be one integer in 0..{n - 1}, got {action!r}")
    i = int(a.reshape(()))
    if not 0 <= i < n:
        raise ValueError(f"action {i} is out of range 0..{n - 1}")
    return i


class DiscreteMatch(gym.ActionWrapper):
    """PlaceMatch-v0 with a flat ``Discrete(sum m_i + 1)`` action space.

    Action ``a < sum m_i`` answers the ``a``-th frame of all reference frames in map
    order (``map.locate(a)``: reference 0's frames first); the last action, ``sum m_i``,
    abstains without a guess. Observations, rewards and info are the environment's.
    The action space follows the map: if ``configure()`` changes it, it is redefined at
    the next reset.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._define(_base(env).map)

    def _define(self, map_info: Any) -> None:
        self._map = map_info
        self.abstain_index = int(sum(map_info.lengths))
        self.action_space = spaces.Discrete(self.abstain_index + 1)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if info["map"] is not self._map:
            self._define(info["map"])
        return obs, info

    def action(self, action: Any) -> dict[str, Any]:
        from .env import abstain_action, match_action

        a = _check_discrete(action, self.abstain_index + 1)
        if a == self.abstain_index:
            return abstain_action()
        ref, frame = self._map.locate(a)
        return match_action(int(ref), int(frame))


#: the proposal features :class:`WindowedMatch` appends to the observation, in order
#: (all in [-1, 1]; then one entry per reference: 1 for the proposal's reference)
PROPOSAL_FEATURES = (
    "proposal_confidence",  # 1 - cost of the proposal (max-flow: its newest-frame cost)
    "proposal_window_confidence",  # 1 - mean cost along the proposal's path over the window
    "proposal_mode_track", "proposal_mode_relocalised", "proposal_mode_global",  # how max-flow found it
    "proposal_step",  # frames moved since the previous proposal, / 10, clipped
    "proposal_position",  # frame / (m_i - 1)
    "nearest_confidence",  # best single-frame cosine over the map
    "proposal_vs_nearest",  # cosine at the proposal minus the best cosine (<= 0)
    "nearest_distance",  # |s of nearest's frame - s of the proposal's| / SPREAD_SCALE_M, clipped
    "reference_margin",  # cost of the second-best reference minus the best's, clipped (0 with one reference)
    "reference_spread",  # max - min of the references' own matches' s / SPREAD_SCALE_M, clipped (0 with one)
    "proposal_vs_others",  # |s of the proposal - median s of the other references' matches| / SPREAD_SCALE_M
)
#: metres that make a distance feature 1. Positions along the route of *map* frames
#: (``map.s``) are part of the map, so an agent may compare where its matches in the
#: different references lie: on the demo scenario the references' disagreement tells
#: max-flow's errors apart better than its cost does (AUROC 0.80-0.85 against 0.70-0.73)
SPREAD_SCALE_M = 20.0


class Proposer:
    """A proposal for every test frame, from an agent, with features saying how reliable it is.

    Runs ``agent`` (``"maxflow"`` by default: the online max-flow alignment) on each
    observation, exactly once per frame, and single-frame nearest neighbour beside it.
    ``__call__`` returns ``(reference, frame, features)``: the agent's guess (nearest
    neighbour's where the agent has none) and the :data:`PROPOSAL_FEATURES` plus a
    one-hot of the reference, float32. Shared by :class:`WindowedMatch` and the learned
    agent, so a trained policy sees the same features when it is run.
    """

    def __init__(self, agent: str = "maxflow", agent_config: Mapping[str, Any] | None = None) -> None:
        from .agents import make_agent

        self.agent_name = agent
        self.agent_config = dict(agent_config or {})
        self.agent = make_agent(agent, self.agent_config)  # a bad name or option fails here
        self.map: Any = None

    def num_features(self, num_references: int) -> int:
        return len(PROPOSAL_FEATURES) + int(num_references)

    #: test frames whose whole-map similarities :meth:`__call__` keeps (FIFO; ~30 KB each on
    #: the demo's map): training replays the same test frames episode after episode
    SIMS_CACHE_SIZE = 1024

    def reset(self, map_info: Any, info: dict[str, Any] | None = None) -> None:
        if map_info is not self.map:
            self._sims_cache: dict[tuple[Any, int], tuple[np.ndarray, np.ndarray]] = {}
        self.map = map_info
        self.agent.reset(map_info, info)
        self._prev_frame: int | None = None

    def _similarities(self, q: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """``stacked_descriptors() @ q``, kept per test frame: this whole-map product was as
        long as max-flow's own step (~0.9 ms each on the demo). A kept one is used only for
        the very same query (compared in full), so the features cannot change."""
        key = (info.get("test_run"), info.get("test_frame"))
        if key[1] is None:
            return self.map.stacked_descriptors() @ q
        hit = self._sims_cache.get(key)
        if hit is not None and np.array_equal(hit[0], q):
            return hit[1]
        sims = self.map.stacked_descriptors() @ q
        sims.setflags(write=False)  # shared by later calls
        if len(self._sims_cache) >= self.SIMS_CACHE_SIZE:
            self._sims_cache.pop(next(iter(self._sims_cache)))
        self._sims_cache[key] = (np.array(q, copy=True), sims)
        return sims

    def __call__(self, obs: np.ndarray, info: dict[str, Any]) -> tuple[int, int, np.ndarray]:
        m = self.map
        action = self.agent.act(obs, info)
        q = self.agent.describe(obs)
        sims = self._similarities(q, info)
        best = int(np.argmax(sims))
        nn_ref, nn_frame = (int(x) for x in m.locate(best))
        if action.get("reference") is None:
            ref, frame, conf = nn_ref, nn_frame, float(sims[best])
        else:
            ref, frame = int(action["reference"]), int(action["frame"])
            conf = float(action.get("confidence", sims[m.offsets[ref] + frame]))
        last = getattr(self.agent, "last", {}) or {}
        mode = last.get("mode", "")
        window_cost = last.get("window_cost")
        cost = last.get("cost")
        f = np.zeros(self.num_features(len(m)), np.float32)
        f[0] = conf
        f[1] = 1.0 - float(window_cost[ref]) if window_cost is not None else conf
        f[2], f[3], f[4] = mode == "track", mode == "relocalised", mode == "global"
        f[5] = 0.0 if self._prev_frame is None else (frame - self._prev_frame) / 10.0
        f[6] = frame / max(1, m.lengths[ref] - 1)
        f[7] = float(sims[best])
        f[8] = float(sims[m.offsets[ref] + frame] - sims[best])
        s_prop = float(m.s[ref][frame])
        f[9] = abs(float(m.s[nn_ref][nn_frame]) - s_prop) / SPREAD_SCALE_M
        if cost is not None and len(cost) > 1 and np.isfinite(cost).sum() > 1:
            c = np.sort(np.asarray(cost)[np.isfinite(cost)])
            f[10] = c[1] - c[0]
        frames = last.get("frame")
        if frames is not None and len(frames) > 1:
            pos = np.array([m.s[i][k] for i, k in enumerate(frames) if k >= 0], dtype=np.float64)
            others = np.array([m.s[i][k] for i, k in enumerate(frames) if k >= 0 and i != ref], dtype=np.float64)
            if len(pos) > 1:
                f[11] = (pos.max() - pos.min()) / SPREAD_SCALE_M
            if len(others):
                f[12] = abs(s_prop - float(np.median(others))) / SPREAD_SCALE_M
        f[len(PROPOSAL_FEATURES) + ref] = 1.0
        self._prev_frame = frame
        return ref, frame, np.clip(f, -1.0, 1.0)


def offset_action(ref: int, frame: int, a: int, window: int, length: int, confidence: float | None = None) -> dict[str, Any]:
    """:class:`WindowedMatch`'s action ``a`` around the proposal ``(ref, frame)`` as an env action.

    ``a`` in ``0..2w`` answers ``frame + a - w`` (clipped to the reference); ``2w + 1``
    abstains, naming the proposal as the guess.
    """
    from .env import match_action

    if a == 2 * window + 1:
        return match_action(ref, frame, confidence, abstain=True)
    return match_action(ref, int(np.clip(frame + a - window, 0, length - 1)), confidence)


class WindowedMatch(gym.Wrapper):
    """PlaceMatch-v0 with a small ``Discrete(2w + 2)`` action around a proposal.

    Every observation gets a proposal from a :class:`Proposer` (the online max-flow agent
    by default). Action ``a`` in ``0..2w`` answers the proposal's reference, frame
    ``proposal + a - w`` (clipped to the reference; ``a = w`` takes the proposal as it
    is); action ``2w + 1`` abstains, naming the proposal as the guess. The policy's job
    is to correct the proposal and, above all, to learn when not to trust it.

    Observations: with ``features=True`` (default) the proposal's features (see
    :data:`PROPOSAL_FEATURES`) are appended: descriptor observations become one flat
    ``Box(-1, 1, (D + F,), float32)``; image observations a ``Dict`` of ``"image"`` and
    ``"features"`` Boxes (SB3's ``MultiInputPolicy``). ``info["proposal"]`` holds
    ``{"reference", "frame"}`` for the observation returned.

    Args:
        env: a PlaceMatch-v0 environment.
        window: ``w``, the largest offset (frames).
        proposer: the agent whose answer is the proposal (a name in ``placeenv.agents``).
        proposer_config: its configuration.
        features: append the proposal's features to the observation.
    """

    def __init__(self, env: gym.Env, window: int = 5, proposer: str | Proposer = "maxflow",
                 proposer_config: Mapping[str, Any] | None = None, features: bool = True) -> None:
        _check_window(window)
        super().__init__(env)
        base = _base(env)
        self.window = int(window)
        self.features = bool(features)
        self.proposer = proposer if isinstance(proposer, Proposer) else Proposer(proposer, proposer_config)
        self.abstain_index = 2 * self.window + 1
        self.action_space = spaces.Discrete(2 * self.window + 2)
        self._define(base)
        self._proposal: tuple[int, int] | None = None

    def _define(self, base: Any) -> None:
        self._map = base.map
        inner = base.observation_space
        if not self.features:
            self.observation_space = inner
            return
        box = spaces.Box(-1.0, 1.0, shape=(self.proposer.num_features(len(base.map)),), dtype=np.float32)
        if len(inner.shape) == 1:
            self.observation_space = spaces.Box(-1.0, 1.0, shape=(inner.shape[0] + box.shape[0],), dtype=np.float32)
        else:
            self.observation_space = spaces.Dict({"image": inner, "features": box})

    def _observe(self, obs: np.ndarray, info: dict[str, Any]) -> Any:
        ref, frame, feats = self.proposer(obs, info)
        self._proposal = (ref, frame)
        self._feats = feats
        info["proposal"] = {"reference": ref, "frame": frame}
        return self._combine(obs, feats)

    def _combine(self, obs: np.ndarray, feats: np.ndarray) -> Any:
        if not self.features:
            return obs
        if isinstance(self.observation_space, spaces.Dict):
            return {"image": obs, "features": feats}
        return np.concatenate([obs.astype(np.float32, copy=False), feats])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if info["map"] is not self._map:
            self._define(self.env.unwrapped)
        self.proposer.reset(info["map"], info)
        return self._observe(obs, info), info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if self._proposal is None:
            from gymnasium.error import ResetNeeded

            raise ResetNeeded("Cannot call step() before reset()")
        a = _check_discrete(action, self.abstain_index + 1)
        ref, frame = self._proposal
        obs, reward, terminated, truncated, info = self.env.step(
            offset_action(ref, frame, a, self.window, self._map.lengths[ref]))
        if terminated or truncated:
            # the last observation repeats the answered frame: the proposer must not see it twice
            info["proposal"] = {"reference": ref, "frame": frame}
            self._proposal = None
            return self._combine(obs, self._feats), reward, terminated, truncated, info
        return self._observe(obs, info), reward, terminated, truncated, info


# --------------------------------------------------------------------------- compact observations

#: how :class:`CompactObservation` may project a descriptor
COMPACT_METHODS = ("random", "pca")


class CompactObservation(gym.ObservationWrapper):
    """Descriptor observations projected onto ``dim`` fixed directions: a small policy input.

    A descriptor observation is ``D``-dimensional (HOG on the demo: 6,912), which makes an
    MLP policy's first layer, and so PPO on two cores, slow. This wrapper replaces the
    descriptor part of the observation with ``y = P x``, ``P`` a fixed ``(dim, D)`` matrix
    with orthonormal rows, so ``|y| <= |x| = 1`` and every entry stays in ``[-1, 1]``:

    - ``method="random"`` (default): a seeded random projection (the orthonormalised
      columns of a ``(D, dim)`` standard normal matrix, ``numpy.random.default_rng(seed)``);
      by Johnson-Lindenstrauss it keeps cosines between descriptors to about
      ``1 / sqrt(dim)``, whatever the data;
    - ``method="pca"``: the ``dim`` principal directions of the *map's* descriptors (the
      reference runs, which the agent may know; never the test run), centred for the
      fit, applied uncentred so the bound above holds. Deterministic for a given map.

    The projection is made once from the map (at construction, and again at a reset
    whose map changed through ``configure()``). Whatever follows the descriptor in the
    observation (:class:`WindowedMatch`'s proposal features) is kept as it is.

    ## Observation Space

    ``Box(-1, 1, (dim + F,), float32)``, ``F`` the entries after the descriptor (0 for
    PlaceMatch-v0 and PlaceMatchDiscrete-v0). Actions, rewards and info are unchanged.

    Args:
        env: PlaceMatch-v0 with ``obs_type="descriptor"``, possibly wrapped by
            :class:`DiscreteMatch` or :class:`WindowedMatch` (a flat ``Box`` observation).
        dim: output dimensions of the descriptor part, ``1 <= dim <= D`` (and, for PCA,
            at most the number of map frames).
        method: one of :data:`COMPACT_METHODS`.
        seed: the random projection's seed (unused by PCA).
    """

    def __init__(self, env: gym.Env, dim: int = 64, method: str = "random", seed: int = 0) -> None:
        if isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1:
            raise ValueError(f"compact observation dim {dim!r} must be a positive integer")
        if method not in COMPACT_METHODS:
            raise ValueError(f"compact observation method {method!r} must be one of {COMPACT_METHODS}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise ValueError(f"compact observation seed {seed!r} must be an integer")
        super().__init__(env)
        self.dim, self.method, self.seed = int(dim), method, int(seed)
        self._define(_base(env).map)

    def _define(self, map_info: Any) -> None:
        inner = self.env.observation_space
        d = int(map_info.descriptor_dim)
        if not isinstance(inner, spaces.Box) or len(inner.shape) != 1 or inner.shape[0] < d:
            raise TypeError(f"CompactObservation needs flat descriptor observations (obs_type='descriptor'), "
                            f"got {inner}")
        if self.dim > d:
            raise ValueError(f"compact observation dim {self.dim} is more than the descriptor's {d}")
        self._map, self._d, self._rest = map_info, d, inner.shape[0] - d
        self.projection = self._fit(map_info)
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.dim + self._rest,), dtype=np.float32)

    def _fit(self, map_info: Any) -> np.ndarray:
        if self.method == "random":
            g = np.random.default_rng(self.seed).standard_normal((self._d, self.dim))
            q, _ = np.linalg.qr(g)  # (D, dim), orthonormal columns
            return np.ascontiguousarray(q.T, dtype=np.float32)
        x = np.asarray(map_info.stacked_descriptors(), dtype=np.float64)
        if self.dim > len(x):
            raise ValueError(f"compact observation dim {self.dim}: PCA of the map has at most {len(x)} directions "
                             f"({len(x)} map frames); use method='random' or a smaller dim")
        _, _, vt = np.linalg.svd(x - x.mean(axis=0), full_matrices=False)
        # a component's sign is arbitrary: fix it (largest entry positive) so the map decides alone
        signs = np.sign(vt[np.arange(len(vt)), np.abs(vt).argmax(axis=1)])
        return np.ascontiguousarray((vt * signs[:, None])[: self.dim], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        if info["map"] is not self._map:
            self._define(info["map"])
        return self.observation(obs), info

    def observation(self, observation: np.ndarray) -> np.ndarray:
        x = np.asarray(observation, dtype=np.float32)
        y = self.projection @ x[: self._d]
        # rounding may step a hair outside [-1, 1]; the space promises inside
        return np.concatenate([np.clip(y, -1.0, 1.0), x[self._d :]]).astype(np.float32, copy=False)


def _compact(env: gym.Env, compact_obs: int | None, compact_method: str, compact_seed: int) -> gym.Env:
    return env if compact_obs is None else CompactObservation(env, compact_obs, compact_method, compact_seed)


def _env_kwargs(kwargs: dict[str, Any]) -> dict[str, Any]:
    # the discrete ids default to descriptor observations (an MLP's input), however given
    if "obs_type" not in kwargs and "obs_type" not in (kwargs.get("config") or {}):
        kwargs = {**kwargs, "obs_type": "descriptor"}
    return kwargs


def make_discrete_env(compact_obs: int | None = None, compact_method: str = "random", compact_seed: int = 0,
                      **kwargs: Any) -> gym.Env:
    """Entry point of ``PlaceMatchDiscrete-v0``: the env's keyword arguments / ``config``;
    ``compact_obs=dim`` adds :class:`CompactObservation` (``compact_method``, ``compact_seed``)."""
    from .env import PlaceMatchEnv

    _check_compact(compact_obs, compact_method)
    return _compact(DiscreteMatch(PlaceMatchEnv(**_env_kwargs(kwargs))), compact_obs, compact_method, compact_seed)


def make_windowed_env(window: int = 5, proposer: str = "maxflow", proposer_config: Mapping[str, Any] | None = None,
                      features: bool = True, compact_obs: int | None = None, compact_method: str = "random",
                      compact_seed: int = 0, **kwargs: Any) -> gym.Env:
    """Entry point of ``PlaceMatchWindowed-v0``: the wrapper's arguments, then the env's;
    ``compact_obs=dim`` adds :class:`CompactObservation` (the proposal features kept)."""
    from .env import PlaceMatchEnv

    # the wrapper's arguments are checked before the env loads anything
    _check_window(window)
    _check_compact(compact_obs, compact_method)
    made = Proposer(proposer, proposer_config)
    env = WindowedMatch(PlaceMatchEnv(**_env_kwargs(kwargs)), window, made, features=features)
    return _compact(env, compact_obs, compact_method, compact_seed)


def _check_compact(dim: Any, method: Any) -> None:
    if dim is not None and (isinstance(dim, bool) or not isinstance(dim, (int, np.integer)) or dim < 1):
        raise ValueError(f"compact_obs {dim!r} must be a positive integer or None")
    if method not in COMPACT_METHODS:
        raise ValueError(f"compact_method {method!r} must be one of {COMPACT_METHODS}")


def _check_window(window: Any) -> None:
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 0:
        raise ValueError(f"window {window!r} must be an integer >= 0")


__all__ = [
    "LocalisationScore", "DiscreteMatch", "WindowedMatch", "CompactObservation", "COMPACT_METHODS", "Proposer", "PROPOSAL_FEATURES", "SPREAD_SCALE_M", "offset_action",
    "make_discrete_env", "make_windowed_env", "summarise", "pr_summary", "write_log_csv", "LOG_FIELDS", "WITHIN_M",
]
