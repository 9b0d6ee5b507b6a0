"""The default alignment run online (agent "global"): episodes, re-timed runs, causality, detours, config."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

import placeenv  # noqa: F401
from placeenv.agents import AGENTS, agent_class, make_agent
from placeenv.agents.base import run_episode
from placeenv.agents.global_align import GlobalAlignAgent
from placeenv.env import PlaceMatchEnv, ReferenceMap
from placeenv.wrappers import LocalisationScore

D = 48
#: per-component noise of a frame (a place signature's components have spread ~1.8): single
#: frames are right about 3 times in 4 within +-2 frames
NOISE = 2.0


@dataclass
class FakeRun:
    """What ReferenceMap reads of a run."""

    name: str
    s: np.ndarray
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.s)

    @property
    def xy(self) -> np.ndarray:
        return np.stack([self.s, np.zeros_like(self.s)], axis=1)


def places(n: int, seed: int) -> np.ndarray:
    """``(n, D)`` smooth place signatures: neighbouring places alike, far ones not."""
    rng = np.random.default_rng(seed)
    raw = rng.standard_normal((n + 8, D))
    k = np.hanning(9)[:, None]
    return np.stack([(raw[i:i + 9] * k).sum(axis=0) for i in range(n)])


def looks(p: np.ndarray, condition: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    x = p + condition + noise * rng.standard_normal(p.shape)
    return (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


@pytest.fixture(scope="module")
def world() -> dict:
    """A 200-frame reference and a re-timed test run of the same route in another condition."""
    rng = np.random.default_rng(3)
    route = places(200, 0)
    ref = looks(route, 1.5 * rng.standard_normal(D), NOISE, rng)
    # speed 1.5 for 40 frames, 0.6 for 50, then 1 (the test covers place 0 .. ~145)
    speed = np.r_[np.full(40, 1.5), np.full(50, 0.6), np.full(56, 1.0)]
    s = np.concatenate([[0.0], np.cumsum(speed[:-1])])
    truth = np.rint(s).astype(int)
    test = looks(route[truth], 1.5 * rng.standard_normal(D), NOISE, rng)
    m = ReferenceMap([FakeRun("ref", np.arange(200.0))], [ref], "fake", {})
    return {"map": m, "test": test, "truth": truth, "rng": rng, "route": route}


def play(agent: GlobalAlignAgent, m: ReferenceMap, frames: np.ndarray) -> list[tuple[int, int, int, float]]:
    agent.reset(m)
    out = []
    for x in frames:
        a = agent.act(x, {})
        out.append((int(a["reference"]), int(a["frame"]), int(a["abstain"]), float(a["confidence"])))
    return out


def test_registered_with_its_config_refused_before_work() -> None:
    assert AGENTS["global"] == "placeenv.agents.global_align:GlobalAlignAgent"
    assert agent_class("global") is GlobalAlignAgent
    from aligner.global_align import HIDDEN_COST, JUMP_COST
    from aligner.sequence_costs import HALF_LENGTH

    c = make_agent("global").config
    assert (c["hidden_cost"], c["jump_cost"], c["half_length"]) == (HIDDEN_COST, JUMP_COST, HALF_LENGTH)
    # the shortest window whose quarter cap (line_half_length) keeps the default half-length
    from aligner.global_align import line_half_length

    assert line_half_length(c["window"], [10**4], HALF_LENGTH) == HALF_LENGTH
    assert line_half_length(c["window"] - 1, [10**4], HALF_LENGTH) < HALF_LENGTH
    for bad, key in (({"window": 0}, "window"), ({"window": 2.5}, "window"), ({"window": True}, "window"),
                     ({"half_length": -1}, "half_length"), ({"hidden_cost": float("nan")}, "hidden_cost"),
                     ({"jump_cost": -1.0}, "jump_cost"), ({"jump_cost": "2"}, "jump_cost"),
                     ({"max_score": float("inf")}, "max_score")):
        with pytest.raises(ValueError, match=f"agent 'global': {key}"):
            make_agent("global", bad)
    with pytest.raises(ValueError, match=r"unknown option\(s\) \['windw'\]"):
        make_agent("global", {"windw": 81})


def test_one_default_descriptor_offline_and_online() -> None:
    from aligner.global_align import DEFAULT_DESCRIPTOR

    # the online agent describes frames with the map's extractor: the env's default
    assert PlaceMatchEnv.default_config()["descriptor"] == DEFAULT_DESCRIPTOR


def test_a_retimed_run_is_mostly_right(world: dict) -> None:
    out = play(make_agent("global"), world["map"], world["test"])
    frame = np.array([o[1] for o in out])
    right = np.abs(frame - world["truth"]) <= 2
    # single frames are far weaker on this run: the sequence is what decides
    nearest = np.argmax(world["test"] @ world["map"].descriptors[0].T, axis=1)
    print(right.mean(), (np.abs(nearest - world["truth"]) <= 2).mean())
    assert right.mean() >= 0.85 and right.mean() > (np.abs(nearest - world["truth"]) <= 2).mean() + 0.1
    assert np.mean([o[2] for o in out]) < 0.1  # a route the map holds: it answers
    conf = np.array([o[3] for o in out])
    assert ((conf >= 0) & (conf <= 1)).all()
    # its confidence ranks answers: the right ones are surer on average
    assert conf[right].mean() > conf[~right].mean()


def test_answers_are_causal(world: dict) -> None:
    test, t0 = world["test"], 70
    changed = test.copy()
    changed[t0 + 1:] = looks(places(len(test) - t0 - 1, 9), 0.0, 0.3, world["rng"])
    a, b = play(make_agent("global"), world["map"], test), play(make_agent("global"), world["map"], changed)
    assert a[: t0 + 1] == b[: t0 + 1]  # bit for bit, confidences included
    assert a[t0 + 1:] != b[t0 + 1:]


def test_abstains_on_a_detour_the_map_never_saw(world: dict) -> None:
    rng = np.random.default_rng(11)
    route, cond = world["route"], 1.5 * rng.standard_normal(D)
    # 60 matched frames, a 40-frame detour of unrelated frames, 60 matched frames again further on
    detour = looks(rng.standard_normal((40, D)) * 1.8, cond, NOISE, rng)
    test = np.concatenate([looks(route[20:80], cond, NOISE, rng), detour, looks(route[120:180], cond, NOISE, rng)])
    out = play(make_agent("global"), world["map"], test)
    abstain = np.array([o[2] for o in out], bool)
    on_detour, matched = abstain[60:100], np.r_[abstain[10:60], abstain[110:]]
    print(on_detour.mean(), matched.mean(), "".join("a" if a else "." for a in abstain))
    # (measured: 0.25 against 0.0; it lags ~15 frames into the detour, where the route's backward
    # lines still hold, and from hidden any frame is free, so single lucky lines answer)
    assert on_detour.mean() >= matched.mean() + 0.15 and matched.mean() <= 0.05
    # and where it still answers on the detour it is less sure than on the route
    conf = np.array([o[3] for o in out])
    assert conf[60:100].mean() < conf[np.r_[10:60, 110:160]].mean()


def test_full_episode_in_the_env(synthetic_moderate: Path) -> None:
    env = LocalisationScore(gym.make("PlaceMatch-v0", dataset=synthetic_moderate, obs_type="descriptor", start="first"))
    res = {name: run_episode(env, make_agent(name), seed=0) for name in ("global", "nearest")}
    env.close()
    g, nn = res["global"], res["nearest"]
    print({k: (round(v["precision"], 3), round(v["auc"], 3)) for k, v in res.items()})
    assert g["steps"] == nn["steps"] == 140
    assert g["precision"] > nn["precision"] and g["precision"] >= 0.85 and 0 < g["auc"] <= 1
