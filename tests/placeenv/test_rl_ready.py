"""PlaceMatch-v0 for the RL ecosystem, without Stable-Baselines3 (so CI always runs it):
highway-env-style configuration, spec, human rendering, contains() == step(), vector
envs with the optional keys, strict reset options, and the discrete wrappers' spaces."""
from __future__ import annotations

import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import placeenv
from placeenv.agents import make_agent
from placeenv.env import MAX_EPISODE_STEPS, InvalidActionError, MatchSpace, PlaceMatchEnv, abstain_action, match_action
from placeenv.wrappers import PROPOSAL_FEATURES, DiscreteMatch, WindowedMatch

LENGTHS = (120, 100, 110)  # the synthetic dataset's references: day, dusk, winter


def _descriptor_env(ds: Path, **kwargs) -> PlaceMatchEnv:
    return PlaceMatchEnv(dataset=ds, obs_type="descriptor", **kwargs)


# --------------------------------------------------------------------------- configuration


def test_default_config_matches_the_documented_keys() -> None:
    c = PlaceMatchEnv.default_config()
    assert c["obs_type"] == "image" and c["start"] == "random" and c["tolerance_m"] == 10.0
    assert c["reward_correct"] == 1.0 and c["reward_wrong"] == -1.0 and c["reward_abstain"] == 0.0
    # every key is in the docstring's table
    for key in c:
        assert f"`{key}`" in PlaceMatchEnv.__doc__, key
    assert "## Vectorized environment" in PlaceMatchEnv.__doc__


def test_config_in_gym_make_and_keyword_aliases(synthetic_dataset: Path) -> None:
    a = gym.make("PlaceMatch-v0", config={"dataset": synthetic_dataset, "obs_type": "descriptor", "episode_length": 7})
    b = gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", episode_length=7)
    c = gym.make("PlaceMatch-v0", config={"obs_type": "descriptor"}, dataset=synthetic_dataset, episode_length=7)
    for e in (a, b, c):
        assert e.unwrapped.config == {**PlaceMatchEnv.default_config(), "dataset": synthetic_dataset,
                                      "obs_type": "descriptor", "episode_length": 7}
        assert e.observation_space.shape == (e.unwrapped.map.descriptor_dim,)
        assert e.reset(seed=0)[1]["episode_length"] == 7
        e.close()
    with pytest.raises(ValueError, match=r"unknown configuration key\(s\) \['episode_len'\]"):
        gym.make("PlaceMatch-v0", config={"dataset": synthetic_dataset, "episode_len": 3})
    with pytest.raises(ValueError, match="'obs_type' given twice"):
        gym.make("PlaceMatch-v0", config={"obs_type": "image"}, obs_type="descriptor", dataset=synthetic_dataset)
    with pytest.raises(ValueError, match="config must be a dict"):
        PlaceMatchEnv(synthetic_dataset)


def test_configure_takes_effect_at_the_next_reset(synthetic_dataset: Path) -> None:
    e = gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", start="first")
    base = e.unwrapped
    _, info = e.reset(seed=0)
    assert info["episode_length"] == 140 and info["test_run"] == "night"
    map_before = base.map
    # episode keys: no reload, the same map
    base.configure({"episode_length": 5, "reward_wrong": -3.0})
    assert base.config["episode_length"] == 5
    _, r, *_ = e.step(match_action(0, 0))  # the running episode is unchanged ...
    assert r in (1.0, -1.0)
    _, info = e.reset(seed=0)  # ... the next one has the new settings
    assert info["episode_length"] == 5 and info["map"] is map_before
    far = int(np.argmax(np.abs(map_before.s[0] - info["s"])))
    assert e.step(match_action(0, far))[1] == -3.0
    # a data key: the map and test run are loaded again
    base.configure({"test_run": "winter", "references": ["day", "dusk"]})
    _, info = e.reset(seed=0)
    assert info["test_run"] == "winter" and base.map is not map_before and base.map.names == ("day", "dusk")
    assert base.action_space == MatchSpace((120, 100))
    # bad keys and values are rejected at once, naming them, and change nothing
    before = dict(base.config)
    with pytest.raises(ValueError, match=r"unknown configuration key\(s\) \['tolerance'\]"):
        base.configure({"tolerance": 3.0})
    with pytest.raises(ValueError, match="tolerance_m"):
        base.configure({"tolerance_m": -1.0})
    with pytest.raises(ValueError, match="start"):
        base.configure({"start": "middle"})
    assert base.config == before
    # a configuration that fails to load leaves the previous one in force
    base.configure({"dataset": synthetic_dataset.parent / "nowhere"})
    with pytest.raises(ValueError, match="does not exist"):
        e.reset(seed=0)
    assert base.config == before and base.map.names == ("day", "dusk")
    assert e.reset(seed=0)[1]["test_run"] == "winter"
    e.close()


def test_spec_and_registered_ids() -> None:
    for env_id in (placeenv.ENV_ID, placeenv.DISCRETE_ENV_ID, placeenv.WINDOWED_ENV_ID):
        assert gym.spec(env_id).max_episode_steps == MAX_EPISODE_STEPS
    assert gym.spec(placeenv.DISCRETE_ENV_ID).entry_point == "placeenv.wrappers:make_discrete_env"


# --------------------------------------------------------------------------- human rendering


def test_human_render_draws_a_window(synthetic_dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")  # a hidden window: works headless
    e = gym.make("PlaceMatch-v0", dataset=synthetic_dataset, obs_type="descriptor", render_mode="human")
    e.reset(seed=0)
    window = e.unwrapped._window
    assert window is not None and window.get_size()[0] == 3 * window.get_size()[1] * 64 // 48
    e.step(match_action(0, 3))
    assert e.render() is None
    import pygame

    drawn = pygame.surfarray.array3d(window).swapaxes(0, 1)
    assert np.array_equal(drawn, e.unwrapped._render_frame())  # the rgb_array picture, shown
    e.close()
    assert e.unwrapped._window is None


def test_human_render_without_a_display_draws_a_hidden_window(synthetic_dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # headless, as in CI: Gymnasium's check_env makes every declared render mode, so
    # "human" must work (hidden), say once that nothing shows, and never replace a
    # driver the user chose
    from placeenv import render

    monkeypatch.setenv("SDL_VIDEODRIVER", "")  # recorded, so that the fallback is undone afterwards
    for var in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setattr(render, "_HIDDEN_WINDOW_WARNED", False)
    import warnings

    with warnings.catch_warnings(record=True) as log:
        warnings.simplefilter("always")
        e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", render_mode="human")
        e.reset(seed=0)
        e.step(match_action(0, 3))
        e.close()
        PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", render_mode="human").close()
    hidden = [str(w.message) for w in log if "the window is hidden" in str(w.message)]
    assert len(hidden) == 1 and "DISPLAY" in hidden[0]
    import os

    assert os.environ["SDL_VIDEODRIVER"] == "dummy"
    monkeypatch.setenv("SDL_VIDEODRIVER", "x11")
    render.check_display()
    assert os.environ["SDL_VIDEODRIVER"] == "x11"


def test_human_render_without_pygame_is_a_clear_error(synthetic_dataset: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pygame", None)  # import pygame then raises ImportError
    with pytest.raises(ValueError, match="render_mode 'human' needs pygame"):
        PlaceMatchEnv(dataset=synthetic_dataset, render_mode="human")


# --------------------------------------------------------------------------- contains() == step()


def test_contains_agrees_with_step(synthetic_dataset: Path) -> None:
    e = _descriptor_env(synthetic_dataset)
    space = e.action_space
    accepted = [
        abstain_action(),
        {"abstain": True},
        {"reference": 0, "frame": 3},
        {"reference": np.int64(2), "frame": np.int32(109)},
        {"abstain": 1, "reference": 1, "frame": 99},
        {"abstain": 0, "reference": 1, "frame": 4, "confidence": 0.25},
        {"reference": 0, "frame": 3, "confidence": np.array(1.0, np.float32)},
        {"abstain": 1, "reference": None, "frame": None},
        match_action(1, 2, 0.7),
        match_action(0, 5, abstain=True),
    ]
    rejected = [
        5, {}, {"abstain": 0}, {"reference": 0}, {"frame": 3},
        {"reference": 1, "frame": 100},  # past the end of the shorter reference
        {"reference": 3, "frame": 0}, {"reference": 0, "frame": -1}, {"reference": 0, "frame": 1.5},
        {"reference": True, "frame": 0}, {"reference": 0, "frame": 1, "speed": 2},
        {"reference": 0, "frame": 1, "confidence": 1.5}, {"reference": 0, "frame": 1, "confidence": float("nan")},
        {"abstain": 2}, {"reference": 0, "frame": np.array([1, 2])},
    ]
    for expected, actions in ((True, accepted), (False, rejected)):
        for action in actions:
            e.reset(seed=0)
            try:
                e.step(action)
                stepped = True
            except InvalidActionError:
                stepped = False
            assert space.contains(action) == stepped == expected, action
    assert space.contains(abstain_action())


def test_vector_envs_accept_the_optional_keys(synthetic_dataset: Path) -> None:
    for mode in ("sync", "async"):
        envs = gym.make_vec("PlaceMatch-v0", num_envs=3, vectorization_mode=mode,
                            dataset=str(synthetic_dataset), obs_type="descriptor", episode_length=4)
        try:
            envs.reset(seed=0)
            only_match = {"reference": np.array([0, 1, 2]), "frame": np.array([3, 4, 5])}
            assert only_match in envs.action_space
            _, r, *_ , info = envs.step(only_match)
            assert list(info["decision"]["frame"]) == [3, 4, 5] and not info["decision"]["abstain"].any()
            abstain_all = {"abstain": np.ones(3, np.int64)}
            assert abstain_all in envs.action_space
            _, r, *_ , info = envs.step(abstain_all)
            assert (r == 0.0).all() and (info["decision"]["reference"] == -1).all()
            assert {"reference": np.array([0, 1, 2]), "frame": np.array([3, 100, 5])} not in envs.action_space
            with pytest.raises(InvalidActionError, match="must have 3 rows"):
                envs.step({"reference": np.array([0, 1]), "frame": np.array([3, 4])})
        finally:
            envs.close()


def test_reset_options_are_validated_strictly(synthetic_dataset: Path) -> None:
    e = _descriptor_env(synthetic_dataset)
    for bad in ("5", 5.7, True, np.bool_(True), None, [5]):
        with pytest.raises(ValueError, match="reset option 'start' must be an integer"):
            e.reset(options={"start": bad})
    with pytest.raises(ValueError, match="reset option 'test_run' must be a run name"):
        e.reset(options={"test_run": 3})
    with pytest.raises(ValueError, match="reset options must be a dict"):
        e.reset(options=[("start", 5)])
    assert e.reset(options={"start": np.int64(5)})[1]["start_frame"] == 5
    assert e.reset(options={"start": 7})[1]["start_frame"] == 7


# --------------------------------------------------------------------------- the discrete wrappers

#: what Stable-Baselines3 accepts (its check_env and its policies)
SB3_ACTION_SPACES = (spaces.Discrete, spaces.Box, spaces.MultiDiscrete, spaces.MultiBinary)


def _sb3_observation_space_ok(space: spaces.Space) -> bool:
    if isinstance(space, spaces.Box):
        return len(space.shape) in (1, 3) and np.isfinite(space.low).all() and np.isfinite(space.high).all()
    if isinstance(space, spaces.Dict):
        return all(isinstance(s, spaces.Box) for s in space.spaces.values()) and all(map(_sb3_observation_space_ok, space.spaces.values()))
    return False


@pytest.mark.parametrize("env_id", ["PlaceMatchDiscrete-v0", "PlaceMatchWindowed-v0"])
def test_registered_wrappers_have_sb3_spaces(synthetic_dataset: Path, env_id: str) -> None:
    e = gym.make(env_id, dataset=synthetic_dataset, episode_length=6)
    assert isinstance(e.action_space, SB3_ACTION_SPACES) and _sb3_observation_space_ok(e.observation_space)
    assert e.unwrapped.obs_type == "descriptor"  # the ids default to MLP-ready observations
    obs, _ = e.reset(seed=0)
    e.action_space.seed(0)
    done = False
    while not done:
        assert obs in e.observation_space
        obs, r, term, trunc, info = e.step(e.action_space.sample())
        done = term or trunc
    e.close()
    # image observations of the windowed wrapper: a Dict of Boxes (SB3's MultiInputPolicy)
    if env_id == "PlaceMatchWindowed-v0":
        img = gym.make(env_id, dataset=synthetic_dataset, config={"obs_type": "image"}, episode_length=3)
        assert isinstance(img.observation_space, spaces.Dict) and _sb3_observation_space_ok(img.observation_space)
        obs, _ = img.reset(seed=0)
        assert obs in img.observation_space
        img.close()


def test_discrete_match_maps_every_frame_and_abstain(synthetic_dataset: Path) -> None:
    e = DiscreteMatch(_descriptor_env(synthetic_dataset, start="first", episode_length=5))
    assert e.action_space == spaces.Discrete(sum(LENGTHS) + 1)
    e.reset(seed=0)
    for a, (ref, frame) in ((0, (0, 0)), (119, (0, 119)), (120, (1, 0)), (220, (2, 0)), (329, (2, 109))):
        d = e.step(a)[4]["decision"]
        assert (d["reference"], d["frame"], d["abstain"]) == (ref, frame, False)
    e.reset(seed=0)
    d = e.step(sum(LENGTHS))[4]["decision"]
    assert d["abstain"] and d["reference"] == -1
    for bad in (sum(LENGTHS) + 1, -1, 1.5, np.array([1, 2])):
        with pytest.raises(ValueError, match="action"):
            e.step(bad)


def test_windowed_match_offsets_around_the_proposal(synthetic_dataset: Path) -> None:
    w = 2
    e = WindowedMatch(_descriptor_env(synthetic_dataset, start="first", episode_length=20), window=w)
    n_ref = len(LENGTHS)
    assert e.action_space == spaces.Discrete(2 * w + 2)
    assert e.observation_space.shape == (e.unwrapped.map.descriptor_dim + len(PROPOSAL_FEATURES) + n_ref,)
    obs, info = e.reset(seed=0)
    # the proposal is what the max-flow agent answers on the same frames
    mf = make_agent("maxflow")
    mf.reset(info["map"])
    inner_obs = obs[: e.unwrapped.map.descriptor_dim]
    for step in range(19):
        expected = mf.act(inner_obs, info)
        prop = info["proposal"]
        assert (prop["reference"], prop["frame"]) == (expected["reference"], expected["frame"])
        feats = obs[-(len(PROPOSAL_FEATURES) + n_ref):]
        assert feats[len(PROPOSAL_FEATURES) + prop["reference"]] == 1.0 and feats[-n_ref:].sum() == 1.0
        assert np.isclose(feats[0], expected["confidence"], atol=1e-6)
        a = [w, 0, 2 * w, 2 * w + 1][step % 4]  # the proposal, -w, +w, abstain
        obs, _, terminated, truncated, info2 = e.step(a)
        done = terminated or truncated
        d = info2["decision"]
        length = LENGTHS[prop["reference"]]
        assert d["reference"] == prop["reference"]
        if a == 2 * w + 1:
            assert d["abstain"] and d["frame"] == prop["frame"]  # abstaining names the proposal
        else:
            assert not d["abstain"] and d["frame"] == min(max(prop["frame"] + a - w, 0), length - 1)
        info = info2
        inner_obs = obs[: e.unwrapped.map.descriptor_dim]
    with pytest.raises(ValueError, match="window"):
        WindowedMatch(_descriptor_env(synthetic_dataset), window=-1)
    with pytest.raises(ValueError, match="unknown agent"):
        gym.make("PlaceMatchWindowed-v0", dataset=synthetic_dataset, proposer="sift")


def test_proposer_keeps_similarities_per_test_frame_without_changing_a_feature(synthetic_dataset: Path,
                                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    from placeenv.wrappers import Proposer

    def play(env: WindowedMatch) -> list[np.ndarray]:
        out = []
        for seed in (0, 1):  # the second episode replays the first one's test frames
            obs, _ = env.reset(seed=seed)
            out.append(obs)
            for a in range(12):
                obs, *_ = env.step(a % (2 * env.window + 2))
                out.append(obs)
        return out

    kept = WindowedMatch(_descriptor_env(synthetic_dataset, start="first", episode_length=12), window=2)
    got = play(kept)
    cache = kept.proposer._sims_cache
    assert 0 < len(cache) <= 13
    fresh = WindowedMatch(_descriptor_env(synthetic_dataset, start="first", episode_length=12), window=2)
    monkeypatch.setattr(Proposer, "_similarities", lambda self, q, info: self.map.stacked_descriptors() @ q)
    want = play(fresh)
    assert all(np.array_equal(a, b) for a, b in zip(got, want)) and len(got) == len(want)
    monkeypatch.undo()
    # the same frame's key with another query is not served from the cache
    key = next(iter(cache))
    q = -cache[key][0]
    np.testing.assert_array_equal(kept.proposer._similarities(q, {"test_run": key[0], "test_frame": key[1]}),
                                  kept.unwrapped.map.stacked_descriptors() @ q)


def test_learned_agent_without_the_rl_extra_is_a_clear_error(synthetic_dataset: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture) -> None:
    import json
    import sys

    from placeenv.cli import main as cli

    model = tmp_path / "model.zip"
    model.write_bytes(b"PK")
    (tmp_path / "model.json").write_text(json.dumps({"algorithm": "ppo", "wrapper": {"window": 2, "proposer": "maxflow"}}))
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # as if the [rl] extra were not installed
    with pytest.raises(ImportError, match=r"pip install -e '\.\[rl\]'"):
        make_agent("ppo", {"model": str(model)})
    with pytest.raises(SystemExit) as e:
        cli(["run-agent", "--model", str(model), "--dataset", str(synthetic_dataset)])
    assert e.value.code == 2 and "[rl]" in capsys.readouterr().err
    # a plain SB3 zip (no model.json) is no longer refused for its missing record: it gets
    # as far as needing SB3
    (tmp_path / "model.json").unlink()
    with pytest.raises(ImportError, match=r"pip install -e '\.\[rl\]'"):
        make_agent("ppo", {"model": str(model)})


def test_learned_agent_takes_a_plain_sb3_zip(synthetic_dataset: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    # no model.json beside it: PPO on PlaceMatchWindowed-v0's defaults, the window read from
    # the model's Discrete(2w + 2) (SB3 itself is faked: it is not part of `make test`)
    from placeenv.agents import learned

    class FakeModel:
        def __init__(self, n: int) -> None:
            self.action_space = spaces.Discrete(n)

    loaded = {}

    class FakePPO:
        @staticmethod
        def load(path: str, device: str) -> FakeModel:
            loaded["path"] = path
            return FakeModel(loaded["n"])

    monkeypatch.setattr(learned, "load_sb3", lambda algorithm: FakePPO if algorithm == "ppo" else None)
    model = tmp_path / "plain.zip"
    model.write_bytes(b"PK")
    loaded["n"] = 2 * 3 + 2
    agent = make_agent("ppo", {"model": str(model)})
    assert agent.window == 3 and agent._proposer_args == ("maxflow", {}) and loaded["path"] == str(model)
    assert learned.training_record(model)["sidecar"] is None
    loaded["n"] = 7  # not 2w + 2: not a WindowedMatch policy, said so
    with pytest.raises(ValueError, match="not WindowedMatch's Discrete"):
        make_agent("ppo", {"model": str(model)})
    # with a record, the record's window must agree with the model
    (tmp_path / "plain.json").write_text('{"algorithm": "ppo", "wrapper": {"window": 2, "proposer": "maxflow"}}')
    loaded["n"] = 8
    with pytest.raises(ValueError, match="its record says window 2"):
        make_agent("ppo", {"model": str(model)})
    loaded["n"] = 6
    assert make_agent("ppo", {"model": str(model)}).window == 2


# --------------------------------------------------------------------------- compact observations


def test_compact_observation_projects_the_descriptor_and_keeps_the_features(synthetic_dataset: Path) -> None:
    from gymnasium.utils.env_checker import check_env

    from placeenv.wrappers import CompactObservation

    base = _descriptor_env(synthetic_dataset, start="first", episode_length=6)
    d = base.map.descriptor_dim
    e = CompactObservation(base, dim=16, seed=3)
    assert e.observation_space == spaces.Box(-1.0, 1.0, (16,), np.float32)
    obs, _ = e.reset(seed=0)
    raw = base._observation()
    assert obs in e.observation_space and np.allclose(obs, e.projection @ raw, atol=1e-6)
    # orthonormal rows: the projection never lengthens a descriptor (so the Box holds)
    assert np.allclose(e.projection @ e.projection.T, np.eye(16), atol=1e-5)
    # fixed by the seed: another instance with the same seed projects alike, another seed not
    again = CompactObservation(_descriptor_env(synthetic_dataset), dim=16, seed=3)
    other = CompactObservation(_descriptor_env(synthetic_dataset), dim=16, seed=4)
    assert np.array_equal(again.projection, e.projection) and not np.allclose(other.projection, e.projection)
    # PCA of the map keeps more of the map's spread in 16 numbers than a random projection
    pca = CompactObservation(_descriptor_env(synthetic_dataset), dim=16, method="pca")
    x = base.map.stacked_descriptors().astype(np.float64)
    x = x - x.mean(axis=0)
    assert np.linalg.norm(x @ pca.projection.T) > np.linalg.norm(x @ e.projection.T)
    check_env(CompactObservation(_descriptor_env(synthetic_dataset, episode_length=6), dim=8), skip_render_check=True)
    # behind the windowed wrapper: the proposal's features stay as they were, after the projection
    w = WindowedMatch(_descriptor_env(synthetic_dataset, start="first", episode_length=6), window=2)
    cw = CompactObservation(WindowedMatch(_descriptor_env(synthetic_dataset, start="first", episode_length=6), window=2),
                            dim=8)
    wo, _ = w.reset(seed=0)
    co, _ = cw.reset(seed=0)
    assert co.shape == (8 + len(wo) - d,) and np.array_equal(co[8:], wo[d:])
    for bad, message in (({"dim": 0}, "positive integer"), ({"dim": d + 1}, "more than the descriptor"),
                         ({"method": "ica"}, "must be one of"), ({"dim": 10_000, "method": "pca"}, "dim 10000")):
        with pytest.raises(ValueError, match=message):
            CompactObservation(_descriptor_env(synthetic_dataset), **bad)
    with pytest.raises(TypeError, match="flat descriptor observations"):
        CompactObservation(PlaceMatchEnv(dataset=synthetic_dataset, obs_type="image"))


def test_registered_discrete_ids_take_a_compact_observation(synthetic_dataset: Path) -> None:
    from gymnasium.utils.env_checker import check_env

    e = gym.make(placeenv.DISCRETE_ENV_ID, dataset=synthetic_dataset, episode_length=5, compact_obs=32,
                 compact_method="pca")
    assert e.observation_space.shape == (32,)
    check_env(e, skip_render_check=True)  # the render modes are checked per id in test_env
    e.close()
    # the windowed id (its proposer makes check_env slow here: test_env checks that id as made by default)
    e = gym.make(placeenv.WINDOWED_ENV_ID, dataset=synthetic_dataset, episode_length=3, compact_obs=32)
    obs, _ = e.reset(seed=0)
    assert obs.shape == e.observation_space.shape and obs.shape[0] < 64 and obs in e.observation_space
    assert e.step(e.action_space.sample())[0] in e.observation_space
    e.close()
    with pytest.raises(ValueError, match="compact_obs"):
        gym.make(placeenv.DISCRETE_ENV_ID, dataset=synthetic_dataset, compact_obs=-1)


def test_bench_sb3_skips_clearly_without_the_rl_extra(monkeypatch: pytest.MonkeyPatch,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    # the benchmark itself never runs here: without stable-baselines3 it must say so and exit 0
    import importlib.util

    root = Path(__file__).resolve().parents[2]
    spec = importlib.util.spec_from_file_location("bench_sb3", root / "scripts" / "bench_sb3.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("stable_baselines3", "torch") else real(name, *a))
    assert mod.main([]) == 0
    err = capsys.readouterr().err
    assert "skipped" in err and "stable-baselines3" in err and "make setup-rl" in err


def test_a_hidden_human_window_leaves_the_scenes_renderer_working(synthetic_dataset: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    """The hidden window must not touch the process's EGL display: SDL's "offscreen" driver
    terminated it on close, and every later frame of pyrender's (the scenes' renderer, kept
    per process) failed in eglMakeCurrent (scenes/test_generation.py after this module)."""
    from scenes import render as scenes_render

    monkeypatch.setenv("SDL_VIDEODRIVER", "")
    for var in ("SDL_VIDEODRIVER", "DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(var, raising=False)
    r = scenes_render.offscreen((32, 24))
    import numpy as np
    import trimesh

    pyrender = scenes_render._pyrender()

    scene = pyrender.Scene()
    scene.add(pyrender.Mesh.from_trimesh(trimesh.creation.box()))
    pose = np.eye(4)
    pose[2, 3] = 3.0
    scene.add(pyrender.PerspectiveCamera(yfov=1.0), pose=pose)
    before, _ = r.render(scene)
    e = PlaceMatchEnv(dataset=synthetic_dataset, obs_type="descriptor", render_mode="human")
    e.reset(seed=0)
    e.step(match_action(0, 3))
    e.close()
    after, _ = r.render(scene)  # a GLError here with SDL's offscreen driver
    np.testing.assert_array_equal(before, after)
