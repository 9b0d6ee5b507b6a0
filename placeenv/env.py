"""PlaceMatch-v0: visual localisation against earlier experiences, one test frame per step.

The environment class and its configuration; its parts live beside it by name and are
re-exported here (import paths unchanged): the action space and action checking in
:mod:`placeenv.spaces`, the map in :mod:`placeenv.referencemap`, the picture that
``render()`` draws in :mod:`placeenv.render`, the valid configuration values in
:mod:`placeenv.config`. This file stays over ~400 lines because the
class docstring is the environment's spec (about 140 lines) and belongs with the
class, and the class (loading, reset, step) is one concept.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import ResetNeeded

from scenes.dataset import Dataset, Run

from .config import DATA_KEYS, OBS_TYPES, START_MODES, check_config  # noqa: F401  (OBS_TYPES, START_MODES: re-exported)
from .referencemap import ReferenceMap, _readonly
from .render import RENDER_MIN_HEIGHT, check_display, decision_panels, show
from .scenario import ScenarioError, resolve_dataset, run_descriptors
from .spaces import (ACTION_KEYS, BatchedMatchSpace, InvalidActionError, MatchSpace, abstain_action, match_action,
                     parse_action)

#: outcome labels of one decision (see the class docstring)
OUTCOMES = ("TP", "FP", "FN", "TN")
#: the registered spec's ``max_episode_steps``: a cap above any test run here (an episode
#: ends by termination at the end of its test run long before), so RL libraries that read
#: the spec get a finite horizon
MAX_EPISODE_STEPS = 100_000


# --------------------------------------------------------------------------- the environment


class PlaceMatchEnv(gym.Env[np.ndarray, dict]):
    """
    ## Description

    Visual localisation against earlier experiences, in the setting of Hafez, Agarwal and
    Jawahar, "Connecting Visual Experiences using Max-flow Network with Application to
    Visual Localization". A route has been traversed N times before, under other
    conditions (day, dusk, winter, ...): those *reference runs* are the map. Now it is
    traversed again under a new condition and speed profile (the *test run*). Each step
    shows the agent the next test frame; the agent answers which reference frame shows
    the same place, or abstains. The reward comes from the exact ground truth (metres
    along the route) that the simulator recorded.

    ## The map

    `env.unwrapped.map` (also `info["map"]` on reset) is a `ReferenceMap`: per reference
    run its name, frames (`map.frames(i)`, read on demand), descriptors
    (`map.descriptors[i]`, `(m_i, D)` float32, L2-normalised), ground-truth arc length
    `map.s[i]` and positions `map.xy[i]`, and its condition (`map.conditions[i]`).
    `map.describe(images)` turns new frames into comparable descriptors.

    ## Action Space

    A `MatchSpace`, i.e. a `gymnasium.spaces.Dict`:

    | Key          | Space                 | Meaning                                                  |
    |--------------|-----------------------|----------------------------------------------------------|
    | `reference`  | `Discrete(N)`         | index of the reference run (order of `map.names`)        |
    | `frame`      | `Discrete(max m_i)`   | frame index in that reference; must be `< m_i`           |
    | `abstain`    | `Discrete(2)`         | 1: do not commit (optional key, default 0)               |
    | `confidence` | `Box(0, 1, (), f32)`  | how sure the agent is (optional; the PR curve sweeps it) |

    With `abstain=1`, `reference` and `frame` may be left out; if given they are the
    agent's best guess, which is not rewarded but is scored for the PR curve.
    `match_action(ref, frame, confidence)` and `abstain_action()` build actions.
    A frame past the end of a shorter reference, a value out of range, a non-scalar
    value, an unknown or missing key raise `InvalidActionError` (a `ValueError` and a
    `gymnasium.error.InvalidAction`). `action_space.sample()` draws only valid matches.

    ## Observation Space

    - `obs_type="image"` (default): the test frame, `Box(0, 255, (H, W, 3), uint8)` RGB.
    - `obs_type="descriptor"`: its descriptor, `Box(-1, 1, (D,), float32)`, L2-normalised,
      computed once per dataset (cached on disk) with the map's extractor.

    ## Rewards

    The error of a match is `|s_ref - s_test|`, the distance along the route in metres
    between the answered reference frame and the test frame. A match within
    `tolerance_m` earns `reward_correct` (+1), a worse one `reward_wrong` (-1), and
    abstaining `reward_abstain` (0).

    On real runs (`dataset=` a VPR-Bench folder, or a folder of run folders plus a truth file,
    or `{"root": folder, "truth": file, "test_run": name}`; see `placeenv.realdata`) the
    dataset's own ground truth decides instead: the lists of VPR-Bench, a correspondence CSV
    (±2 frames), positions (`tolerance_m`); the error is then in the truth's unit (frames, or
    metres for positions).

    ## Outcomes (in `info["decision"]["outcome"]`)

    A test frame *has a true match* when some reference frame lies within `tolerance_m`
    of it. TP: committed and correct. FP: committed and wrong. FN: abstained although a
    true match exists. TN: abstained and none exists. (The field's recall counts
    committed-but-wrong answers as misses too: R = TP / frames with a true match.)

    ## Starting State

    `reset(seed=...)` picks the test run (uniformly among `test_run` when several are
    given; otherwise the dataset's test run) and the first frame: with `start="random"`
    uniformly among the starts that leave `episode_length` frames (or, when that is
    `None`, at least half the run); with `start="first"` frame 0. `options` may fix
    them: `{"test_run": name, "start": frame}`.

    ## Episode End

    Termination (`terminated=True`) after the last frame of the test run: the route is
    done. Truncation (`truncated=True`, `terminated=False`) after `episode_length`
    frames when the run goes on beyond them: a time limit, as Gymnasium's `TimeLimit`
    and highway-env report it, so RL libraries still bootstrap the value of the frames
    not seen. An episode that reaches the run's end at `episode_length` terminates. The
    registered spec's `max_episode_steps` is `MAX_EPISODE_STEPS` (100,000), a cap no
    test run reaches, so `gym.make` truncates only beyond it. Stepping a finished episode raises `gymnasium.error.ResetNeeded`;
    vector envs reset it automatically.

    ## Arguments (the configuration)

    Configured as in highway-env: `PlaceMatchEnv.default_config()` lists every key and
    its default; `gym.make("PlaceMatch-v0", config={...})` overrides some, and the same
    keys are accepted as plain keyword arguments (aliases; giving one key both ways with
    different values is an error). `env.unwrapped.config` is the configuration in force;
    `env.unwrapped.configure({...})` changes it from the next `reset()` (the map is
    loaded again if a data key changed: dataset, scenario, scenario_seed, size, obs_type,
    descriptor, descriptor_conf, test_run, references, tolerance_m; then the spaces may
    change too). Unknown keys and bad values are rejected at once, naming the key.

    | Key               | Default    | Description                                                      |
    |-------------------|------------|------------------------------------------------------------------|
    | `dataset`         | `None`     | a dataset folder written by `scenes`, or real runs (below)       |
    | `scenario`        | `"demo"`   | a `scenes` preset, generated on first use and cached on disk     |
    | `scenario_seed`   | `0`        | the preset's seed (part of the cache key)                        |
    | `size`            | `None`     | frame size `(W, H)` or `"WxH"` for a scenario (preset default)   |
    | `obs_type`        | `"image"`  | `"image"` or `"descriptor"`                                      |
    | `descriptor`      | `"hog"`    | extractor name (`aligner.descriptors.available()`; `"features"`: |
    |                   |            | given with real runs, see `placeenv.realdata`), and              |
    | `descriptor_conf` | `None`     | its configuration                                                |
    | `test_run`        | `None`     | run name, or a list of candidates; default: the dataset's test   |
    | `references`      | `None`     | reference run names; default: every run that is not a test      |
    | `start`           | `"random"` | `"random"` or `"first"`                                          |
    | `episode_length`  | `None`     | frames per episode; `None`: to the end of the test run           |
    | `tolerance_m`     | `10.0`     | a match is correct within this many metres                       |
    | `reward_correct`, `reward_wrong`, `reward_abstain` | `1, -1, 0` | the three rewards             |
    | `progress`        | `True`     | a progress bar while a scenario is generated                     |

    `render_mode` (not part of the configuration, as in Gymnasium): `None`, `"rgb_array"`
    (`render()` returns the test frame, the chosen frame and the true frame side by side)
    or `"human"` (that picture in a pygame window, drawn at every reset and step at
    `metadata["render_fps"]`; without a display the window is hidden, with one warning,
    so Gymnasium's `check_env` passes headless; `SDL_VIDEODRIVER=dummy` hides it on purpose).

    ## Vectorized environment

    `gym.make_vec("PlaceMatch-v0", num_envs=n, vectorization_mode="sync" | "async", ...)`
    works with either observation type. The batched action space is a `Dict` whose keys
    hold `(n,)` arrays; the optional keys (`abstain`, `confidence`) may be left out of a
    batch as of a single action, and `sample()` stays inside each reference. Sub-envs
    reset automatically when their episode ends (Gymnasium's next-step autoreset). The
    map pickles cheaply (memory-mapped descriptors travel as file names), so async
    workers load nothing twice. For Stable-Baselines3 use the discrete wrappers in
    `placeenv.wrappers` (registered as `PlaceMatchDiscrete-v0` and `PlaceMatchWindowed-v0`).

    ## Info

    Reset and step both return, about the observation they return: `test_run`,
    `test_frame` (its index in the test run), `s` (its arc length, m) and `truth`
    (`{"frame": (N,) nearest frame per reference, "error_m": (N,) its distance,
    "has_match": bool}`; only an oracle should read it). Reset adds `map`, `start_frame`
    and `episode_length`. Step adds `decision` about the frame just answered:
    `test_run`, `test_frame`, `s`, `reference`, `frame` (-1 if none), `abstain`,
    `confidence` (only when the action gave one), `error_m` (only when there is a guess),
    `correct`, `has_match`, `outcome`; no value is NaN, so two infos of the same seed
    and actions compare equal. `error_m` is in `env.unwrapped.error_unit`: metres, or
    frames on real runs whose truth lists frames. On the last step the observation is the answered
    frame again.

    ## Version History

    * v0: Initial version.
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    @classmethod
    def default_config(cls) -> dict[str, Any]:
        """Every configuration key and its default (see "Arguments" above)."""
        return {
            "dataset": None,
            "scenario": None,
            "scenario_seed": 0,
            "size": None,
            "obs_type": "image",
            "descriptor": "hog",
            "descriptor_conf": None,
            "test_run": None,
            "references": None,
            "start": "random",
            "episode_length": None,
            "tolerance_m": 10.0,
            "reward_correct": 1.0,
            "reward_wrong": -1.0,
            "reward_abstain": 0.0,
            "progress": True,
        }

    def __init__(self, config: Mapping[str, Any] | None = None, render_mode: str | None = None, **kwargs: Any) -> None:
        # every argument is checked before any data is generated or loaded
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode {render_mode!r} must be None or one of {self.metadata['render_modes']}")
        if render_mode == "human":
            check_display()
        if config is not None and not isinstance(config, Mapping):
            raise ValueError(f"config must be a dict of configuration keys, got {type(config).__name__}: {config!r} "
                             f"(pass a dataset as dataset=...)")
        for key, value in kwargs.items():
            if config is not None and key in config and config[key] != value:
                raise ValueError(f"configuration key {key!r} given twice with different values: "
                                 f"config={config[key]!r}, keyword={value!r}")
        #: the configuration in force (see "Arguments"); change it with :meth:`configure`
        self.config: dict[str, Any] = self._merged_config(self.default_config(), {**(config or {}), **kwargs})
        self.render_mode = render_mode
        self._window: Any = None  # the pygame window of render_mode="human"
        self._clock: Any = None
        self._pending: set[str] = set()
        self._load()

    def configure(self, config: Mapping[str, Any]) -> None:
        """Merge ``config`` into :attr:`config`; it takes effect at the next ``reset()``.

        Unknown keys and bad values raise a ValueError naming the key, and change nothing.
        """
        if not isinstance(config, Mapping):
            raise ValueError(f"configure() needs a dict of configuration keys, got {type(config).__name__}")
        merged = self._merged_config(self.config, config)
        self._pending |= {k for k in merged if merged[k] != self.config[k]}
        self.config = merged

    @classmethod
    def _merged_config(cls, base: Mapping[str, Any], update: Mapping[str, Any]) -> dict[str, Any]:
        known = cls.default_config()
        unknown = sorted(set(update) - set(known))
        if unknown:
            raise ValueError(f"unknown configuration key(s) {unknown}; known: {sorted(known)}")
        merged = {**base, **update}
        check_config(merged)
        return merged

    def _apply_episode_config(self) -> None:
        c = self.config
        self.start = c["start"]
        self.episode_length = None if c["episode_length"] is None else int(c["episode_length"])
        self.rewards = {"correct": float(c["reward_correct"]), "wrong": float(c["reward_wrong"]), "abstain": float(c["reward_abstain"])}
        self._progress = c["progress"]

    def _load(self) -> None:
        """Load the map and test runs that :attr:`config` names and define the spaces."""
        c = self._loaded_config = dict(self.config)
        dataset, scenario, scenario_seed, size = c["dataset"], c["scenario"], c["scenario_seed"], c["size"]
        obs_type, descriptor, descriptor_conf = c["obs_type"], c["descriptor"], c["descriptor_conf"]
        test_run, references, tolerance_m, progress = c["test_run"], c["references"], c["tolerance_m"], c["progress"]
        self.obs_type = obs_type
        self.tolerance_m = float(tolerance_m)
        self._apply_episode_config()

        from aligner.descriptors import get_extractor

        from .realdata import FEATURES

        if descriptor == FEATURES:  # descriptors given with real runs (placeenv.realdata)
            full_conf: dict[str, Any] = {}
        else:
            extractor = get_extractor(descriptor, descriptor_conf)  # a bad name or option fails here
            if extractor.binary:
                raise ValueError(f"descriptor {descriptor!r} is binary (bit-packed); the environment needs a float descriptor")
            full_conf = extractor.conf

        self.dataset: Dataset = resolve_dataset(dataset, scenario, scenario_seed, size, progress=progress)
        from .realdata import load_spec

        self._real = load_spec(self.dataset.root)  # real runs: their own truth file decides
        self.test_runs, ref_names = _split_runs(self.dataset, test_run, references)

        refs = [self.dataset[n] for n in ref_names]
        ref_desc = [run_descriptors(r, descriptor, descriptor_conf, progress=progress) for r in refs]
        #: the reference runs (see the class docstring); the same object until configure() changes a data key
        self.map = ReferenceMap(refs, ref_desc, descriptor, full_conf)

        self._tests = {name: self._load_test(self.dataset[name], descriptor, descriptor_conf) for name in self.test_runs}
        shapes = {t["shape"] for t in self._tests.values()}
        if len(shapes) > 1:
            raise ScenarioError(f"test runs {self.test_runs} have frames of different sizes {sorted(shapes)}")
        self.frame_shape: tuple[int, int, int] = shapes.pop()
        first = self._tests[self.test_runs[0]]
        #: the unit of `error_m` and of the tolerance that decides correctness: "m", or
        #: "frames" for real runs whose truth is frame lists (VPR-Bench, correspondence CSV)
        self.error_unit: str = first["error_unit"]
        #: that tolerance, in `error_unit` (`tolerance_m`, or the truth's own ±frames)
        self.truth_tolerance: float = first["tolerance"]

        if obs_type == "image":
            self.observation_space = spaces.Box(0, 255, shape=self.frame_shape, dtype=np.uint8)
        else:
            self.observation_space = spaces.Box(-1.0, 1.0, shape=(self.map.descriptor_dim,), dtype=np.float32)
        self.action_space = MatchSpace(self.map.lengths)

        self._test: dict[str, Any] | None = None
        self._j = 0  # index (in the test run) of the frame being shown
        self._end = 0  # one past the episode's last frame
        self._done = True
        self._last: dict[str, Any] | None = None  # the last decision, for render()
        self._test_frame_cache: dict[tuple[str, int], np.ndarray] = {}

    # -- loading
    def _load_test(self, run: Run, descriptor: str, conf: dict[str, Any] | None) -> dict[str, Any]:
        s = run.s
        frames = np.empty((len(run), len(self.map)), dtype=np.int64)
        errors = np.empty((len(run), len(self.map)), dtype=np.float64)
        for i, s_ref in enumerate(self.map.s):
            frames[:, i], errors[:, i] = _nearest(s_ref, s)
        has_match, judge = errors.min(axis=1) <= self.tolerance_m, None
        unit, tolerance = "m", float(self.tolerance_m)
        if self._real is not None:
            from functools import partial

            from aligner.truth import judge_one, truth_errors

            from .realdata import truth_for

            gt = truth_for(self._real, run.name, self.map.names, self.tolerance_m)
            frames, errors, has_match = gt.true_frame.T.copy(), truth_errors(gt), gt.has_true_match()
            judge = partial(judge_one, gt)
            unit, tolerance = ("m" if gt.is_metric else "frames"), float(gt.tolerance)
        test: dict[str, Any] = {
            "run": run,
            "s": _readonly(s.copy()),
            "truth_frame": _readonly(frames),
            "truth_error": _readonly(errors),
            "has_match": _readonly(has_match),
            "judge": judge,
            "error_unit": unit,
            "tolerance": tolerance,
        }
        if self.obs_type == "image":
            test["obs"] = _readonly(run.images())
            test["shape"] = tuple(test["obs"].shape[1:])
        else:
            test["obs"] = run_descriptors(run, descriptor, conf, progress=self._progress)
            import cv2

            im = cv2.imread(str(run.frame_paths()[0]), cv2.IMREAD_COLOR)
            test["shape"] = tuple(im.shape)
        return test

    # -- Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and not isinstance(options, Mapping):
            raise ValueError(f"reset options must be a dict, got {type(options).__name__}: {options!r}")
        options = dict(options or {})
        unknown = set(options) - {"test_run", "start"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}; known: ['start', 'test_run']")
        if "start" in options and (isinstance(options["start"], (bool, np.bool_)) or not isinstance(options["start"], (int, np.integer))):
            raise ValueError(f"reset option 'start' must be an integer frame index, got {type(options['start']).__name__} {options['start']!r}")
        if options.get("test_run") is not None and not isinstance(options["test_run"], str):
            raise ValueError(f"reset option 'test_run' must be a run name (str), got {type(options['test_run']).__name__} {options['test_run']!r}")
        if self._pending:
            # configure() takes effect here, at the start of an episode
            pending, self._pending = self._pending, set()
            if pending & DATA_KEYS:
                self._reload()
            else:
                self._apply_episode_config()
        name = options.get("test_run")
        if name is None:
            name = self.test_runs[int(self.np_random.integers(len(self.test_runs)))] if len(self.test_runs) > 1 else self.test_runs[0]
        elif name not in self._tests:
            raise ValueError(f"reset option test_run {name!r} is not a test run; test runs: {list(self.test_runs)}")
        self._test = self._tests[name]
        m = len(self._test["s"])
        length = min(self.episode_length or m, m)
        if "start" in options:
            start = int(options["start"])
            if not 0 <= start < m:
                raise ValueError(f"reset option start {start} is outside test run {name!r} (0..{m - 1})")
        elif self.start == "first":
            start = 0
        else:
            last_start = m - length if self.episode_length else m - (m + 1) // 2
            start = int(self.np_random.integers(last_start + 1))
        self._j = start
        self._end = min(start + length, m)
        self._done = False
        self._last = None
        info = self._obs_info()
        info.update(map=self.map, start_frame=start, episode_length=self._end - start)
        if self.render_mode == "human":
            self._render_human()
        return self._observation(), info

    def step(self, action: dict[str, Any]) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._test is None:
            raise ResetNeeded("Cannot call step() before reset()")
        if self._done:
            raise ResetNeeded("The episode has ended (terminated or truncated): call reset() before step()")
        abstain, ref, frame, confidence = self._parse_action(action)
        t, j = self._test, self._j
        has_match = bool(t["has_match"][j])
        if ref >= 0 and t["judge"] is not None:
            error, correct = t["judge"](j, ref, frame)
        elif ref >= 0:
            error = abs(float(self.map.s[ref][frame]) - float(t["s"][j]))
            correct = error <= self.tolerance_m
        else:
            error, correct = math.nan, False
        if abstain:
            reward = self.rewards["abstain"]
            outcome = "FN" if has_match else "TN"
        else:
            reward = self.rewards["correct"] if correct else self.rewards["wrong"]
            outcome = "TP" if correct else "FP"
        decision = {
            "test_run": t["run"].name,
            "test_frame": j,
            "s": float(t["s"][j]),
            "reference": ref,
            "frame": frame,
            "abstain": bool(abstain),
            "correct": bool(correct),
            "has_match": has_match,
            "outcome": outcome,
        }
        # a value that is not there is left out, not NaN: NaN != NaN, so Gymnasium's
        # determinism check (and any comparison of two infos) fails on it
        if not math.isnan(confidence):
            decision["confidence"] = confidence
        if not math.isnan(error):
            decision["error_m"] = error
        self._last = decision
        # Gymnasium's convention, which value bootstrapping relies on: the end of the test
        # run is the task's end (terminated); `episode_length` is a time limit (truncated:
        # the frames after it still have a value)
        finished = j + 1 >= self._end
        terminated = finished and self._end >= len(t["s"])
        truncated = finished and not terminated
        if finished:
            self._done = True
        else:
            self._j = j + 1
        info = self._obs_info()
        info["decision"] = dict(decision)
        if self.render_mode == "human":
            self._render_human()
        return self._observation(), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; make the env with render_mode='rgb_array'")
            return None
        if self._test is None:
            raise ResetNeeded("Cannot call render() before reset()")
        if self.render_mode == "human":
            self._render_human()
            return None
        return self._render_frame()

    def close(self) -> None:
        self._close_data()
        if self._window is not None:
            import pygame

            pygame.display.quit()
            self._window = self._clock = None
        super().close()

    def _reload(self) -> None:
        """Load what a changed configuration names; if that fails, the previous one is back."""
        previous = self._loaded_config
        self._close_data()
        try:
            self._load()
        except Exception:
            self.config = previous
            self._load()
            raise

    def _close_data(self) -> None:
        self.map.release()
        self._test_frame_cache.clear()

    def _render_human(self) -> None:
        self._window, self._clock = show(self._window, self._clock, self._render_frame(), self.metadata["render_fps"])

    # -- helpers
    def _observation(self) -> np.ndarray:
        return np.array(self._test["obs"][self._j], copy=True)

    def _obs_info(self) -> dict[str, Any]:
        t, j = self._test, self._j
        return {
            "test_run": t["run"].name,
            "test_frame": j,
            "s": float(t["s"][j]),
            "truth": {
                "frame": t["truth_frame"][j].copy(),
                "error_m": t["truth_error"][j].copy(),
                "has_match": bool(t["has_match"][j]),
            },
        }

    def _parse_action(self, action: Any) -> tuple[int, int, int, float]:
        return parse_action(action, self.map.lengths, self.map.names)

    def _test_image(self, j: int) -> np.ndarray:
        t = self._test
        if self.obs_type == "image":
            return t["obs"][j]
        key = (t["run"].name, j)
        if key not in self._test_frame_cache:
            import cv2

            im = cv2.imread(str(t["run"].frame_paths()[j]), cv2.IMREAD_COLOR)
            if len(self._test_frame_cache) >= 8:
                self._test_frame_cache.pop(next(iter(self._test_frame_cache)))
            self._test_frame_cache[key] = np.ascontiguousarray(im[..., ::-1])
        return self._test_frame_cache[key]

    def _render_frame(self) -> np.ndarray:
        d = self._last
        j = d["test_frame"] if d is not None else self._j
        return decision_panels(self.map, self._test, j, d, self._test_image(j), self.frame_shape)


# --------------------------------------------------------------------------- helpers


def _nearest(s_ref: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per query arc length, the reference frame nearest in s and its distance (m)."""
    order = np.argsort(s_ref, kind="stable")
    sorted_s = s_ref[order]
    hi = np.clip(np.searchsorted(sorted_s, s), 0, len(sorted_s) - 1)
    lo = np.clip(hi - 1, 0, len(sorted_s) - 1)
    pick = np.where(np.abs(sorted_s[lo] - s) <= np.abs(sorted_s[hi] - s), lo, hi)
    return order[pick], np.abs(sorted_s[pick] - s)


def _split_runs(dataset: Dataset, test_run: str | Sequence[str] | None, references: Sequence[str] | None) -> tuple[tuple[str, ...], tuple[str, ...]]:
    names = list(dataset.meta["runs"])
    if test_run is None:
        tests = [dataset.test]
    elif isinstance(test_run, str):
        tests = [test_run]
    else:
        tests = list(test_run)
    bad = [t for t in tests if t not in dataset.runs]
    if bad or not tests:
        raise ScenarioError(f"test_run {bad or tests!r} not in dataset {dataset.root}; runs: {names}")
    if references is None:
        refs = [n for n in names if n not in tests]
    else:
        refs = [references] if isinstance(references, str) else list(references)
        bad = [r for r in refs if r not in dataset.runs]
        if bad:
            raise ScenarioError(f"references {bad!r} not in dataset {dataset.root}; runs: {names}")
        both = sorted(set(refs) & set(tests))
        if both:
            raise ScenarioError(f"runs {both} cannot be both test and reference")
    if not refs:
        raise ScenarioError(f"dataset {dataset.root} has no reference runs besides the test run(s) {tests}")
    return tuple(tests), tuple(refs)


__all__ = [
    "PlaceMatchEnv",
    "ReferenceMap",
    "MatchSpace",
    "InvalidActionError",
    "match_action",
    "abstain_action",
    "parse_action",
    "BatchedMatchSpace",
    "MAX_EPISODE_STEPS",
    "OUTCOMES",
    "RENDER_MIN_HEIGHT",
    "ACTION_KEYS",
]