"""PlaceMatch-v0: visual localisation against earlier experiences, one test frame per step."""
from __future__ import annotations

import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.error import InvalidAction, ResetNeeded
from gymnasium.vector.utils import batch_space, iterate

from scenes.dataset import Dataset, Run

from .scenario import ScenarioError, resolve_dataset, run_descriptors

OBS_TYPES = ("image", "descriptor")
START_MODES = ("random", "first")
ACTION_KEYS = frozenset({"reference", "frame", "abstain", "confidence"})
#: outcome labels of one decision (see the class docstring)
OUTCOMES = ("TP", "FP", "FN", "TN")
#: render() enlarges smaller frames to at least this height
RENDER_MIN_HEIGHT = 240
#: the registered spec's ``max_episode_steps``: a cap above any test run here (an episode
#: ends by termination at the end of its test run long before), so RL libraries that read
#: the spec get a finite horizon
MAX_EPISODE_STEPS = 100_000
#: configuration keys whose change needs the map and test runs loaded again (the others
#: only change how the next episode is played)
DATA_KEYS = frozenset({"dataset", "scenario", "scenario_seed", "size", "obs_type", "descriptor", "descriptor_conf",
                       "test_run", "references", "tolerance_m"})


class InvalidActionError(InvalidAction, ValueError):
    """An action outside the action space: wrong type, key, shape or range; the message says which."""


# --------------------------------------------------------------------------- the map


class ReferenceMap:
    """The map: the N reference runs (earlier experiences) an agent localises against.

    Available from reset as ``env.unwrapped.map`` and ``info["map"]``; the same object for
    the life of the environment unless ``configure()`` changes a data key (treat it as
    read-only: its arrays are).

    Attributes:
        names: reference run names, in action order (``action["reference"]`` indexes them).
        lengths: frames per reference.
        s: per reference, ``(m_i,)`` arc length along the route (m) of every frame.
        xy: per reference, ``(m_i, 2)`` positions (m).
        conditions: per reference, its ``run.json`` (condition, speed profile, camera).
        descriptors: per reference, ``(m_i, D)`` float32 L2-normalised descriptors
            (cosine similarity = dot product), computed with :attr:`descriptor`.
        descriptor, descriptor_conf: the extractor's name and full configuration.
    """

    def __init__(self, runs: Sequence[Run], descriptors: Sequence[np.ndarray], descriptor: str, descriptor_conf: dict[str, Any]) -> None:
        self._runs = tuple(runs)
        self.names: tuple[str, ...] = tuple(r.name for r in runs)
        self.lengths: tuple[int, ...] = tuple(len(r) for r in runs)
        self.s: tuple[np.ndarray, ...] = tuple(_readonly(r.s.copy()) for r in runs)
        self.xy: tuple[np.ndarray, ...] = tuple(_readonly(r.xy.copy()) for r in runs)
        self.conditions: tuple[dict[str, Any], ...] = tuple(dict(r.meta) for r in runs)
        self.descriptors: tuple[np.ndarray, ...] = tuple(_readonly(d) for d in descriptors)
        self.descriptor = descriptor
        self.descriptor_conf = dict(descriptor_conf)
        self._init_caches()

    def _init_caches(self) -> None:
        self._frames: dict[tuple[int, bool], np.ndarray] = {}
        self._frame_lru: dict[tuple[int, int], np.ndarray] = {}
        self._stacked: tuple[np.ndarray, np.ndarray] | None = None
        self._extractor = None

    # -- sizes
    def __len__(self) -> int:
        return len(self.names)

    @property
    def num_references(self) -> int:
        return len(self.names)

    @property
    def max_length(self) -> int:
        return max(self.lengths)

    @property
    def descriptor_dim(self) -> int:
        return int(self.descriptors[0].shape[1])

    # -- all frames as one table (for single-frame search)
    @property
    def offsets(self) -> np.ndarray:
        """``(N + 1,)`` start of each reference in :meth:`stacked_descriptors`."""
        return np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)

    def stacked_descriptors(self) -> np.ndarray:
        """``(sum m_i, D)`` descriptors of all references, concatenated in order."""
        if self._stacked is None:
            self._stacked = (_readonly(np.concatenate(self.descriptors)), self.offsets)
        return self._stacked[0]

    def locate(self, flat: np.ndarray | int) -> tuple[np.ndarray, np.ndarray]:
        """Row(s) of :meth:`stacked_descriptors` -> (reference, frame)."""
        flat = np.asarray(flat)
        ref = np.searchsorted(self.offsets, flat, side="right") - 1
        return ref, flat - self.offsets[ref]

    # -- images (read from disk on demand: the map itself stays small)
    def frames(self, reference: int, gray: bool = False) -> np.ndarray:
        """All frames of one reference: ``(m_i, H, W, 3)`` RGB uint8, or ``(m_i, H, W)`` gray."""
        key = (int(reference), bool(gray))
        if key not in self._frames:
            self._frames[key] = _readonly(self._runs[key[0]].images(gray=gray))
        return self._frames[key]

    def frame(self, reference: int, frame: int) -> np.ndarray:
        """One RGB frame, read from disk (a few recent ones are kept)."""
        key = (int(reference), int(frame))
        if (key[0], False) in self._frames:
            return self._frames[(key[0], False)][key[1]]
        if key not in self._frame_lru:
            import cv2

            im = cv2.imread(str(self._runs[key[0]].frame_paths()[key[1]]), cv2.IMREAD_COLOR)
            if im is None:
                raise OSError(f"frame {key[1]} of reference {self.names[key[0]]} cannot be read")
            if len(self._frame_lru) >= 32:
                self._frame_lru.pop(next(iter(self._frame_lru)))
            self._frame_lru[key] = _readonly(np.ascontiguousarray(im[..., ::-1]))
        return self._frame_lru[key]

    def describe(self, images: np.ndarray) -> np.ndarray:
        """Descriptors of new frames, comparable with :attr:`descriptors`.

        ``images``: one frame or a stack, RGB ``(..., H, W, 3)`` or gray ``(..., H, W)`` uint8.
        Returns ``(n, D)`` float32, L2-normalised.
        """
        from .scenario import normalise_rows, to_gray

        if self._extractor is None:
            from aligner.descriptors import get_extractor

            if self.descriptor == "features":
                raise ValueError("the map's descriptors were given (descriptor='features'): new frames cannot be "
                                 "described; use obs_type='descriptor'")

            self._extractor = get_extractor(self.descriptor, self.descriptor_conf)
        return normalise_rows(self._extractor(to_gray(images)))

    def release(self) -> None:
        """Drop the images read so far."""
        self._init_caches()

    # -- pickling: a memory-mapped descriptor cache travels as its file name, not its bytes,
    # so handing the map to async vector-env callers is cheap.
    def __getstate__(self) -> dict[str, Any]:
        state = {k: v for k, v in self.__dict__.items() if not k.startswith("_") or k == "_runs"}
        state["descriptors"] = tuple(
            ("mmap", d.filename) if isinstance(d, np.memmap) and d.filename else ("array", np.asarray(d))
            for d in self.descriptors
        )
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        descs = []
        for kind, value in state.pop("descriptors"):
            descs.append(np.load(value, mmap_mode="r") if kind == "mmap" else _readonly(value))
        self.__dict__.update(state)
        self.descriptors = tuple(descs)
        self._init_caches()

    def __repr__(self) -> str:
        runs = ", ".join(f"{n}:{m}" for n, m in zip(self.names, self.lengths))
        return f"ReferenceMap({runs}; {self.descriptor} D={self.descriptor_dim})"


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a) if not isinstance(a, np.memmap) else a
    if a.flags.writeable:
        a.setflags(write=False)
    return a


# --------------------------------------------------------------------------- action space


class MatchSpace(spaces.Dict):
    """The action space: ``{"abstain", "reference", "frame", "confidence"}``.

    A :class:`gymnasium.spaces.Dict` that knows each reference's length: ``sample()``
    draws a frame inside the drawn reference and ``contains()`` rejects frames past the
    end of a shorter reference.
    """

    def __init__(self, lengths: Sequence[int], seed: int | None = None) -> None:
        self.lengths = np.asarray(lengths, dtype=np.int64)
        if self.lengths.ndim != 1 or len(self.lengths) == 0 or (self.lengths <= 0).any():
            raise ValueError(f"MatchSpace needs positive reference lengths, got {lengths!r}")
        super().__init__(
            {
                "abstain": spaces.Discrete(2),
                "reference": spaces.Discrete(len(self.lengths)),
                "frame": spaces.Discrete(int(self.lengths.max())),
                "confidence": spaces.Box(0.0, 1.0, shape=(), dtype=np.float32),
            },
            seed=seed,
        )

    def sample(self, mask: dict[str, Any] | None = None, probability: dict[str, Any] | None = None) -> dict[str, Any]:
        out = super().sample(mask=mask, probability=probability)
        if mask is None and probability is None:
            # uniform over the frames of the drawn reference, never past its end
            out["frame"] = np.int64(self.spaces["frame"].np_random.integers(self.lengths[out["reference"]]))
        return out

    def contains(self, x: Any) -> bool:
        """True exactly when :meth:`PlaceMatchEnv.step` accepts ``x`` (optional keys may be left out)."""
        try:
            parse_action(x, self.lengths)
        except InvalidActionError:
            return False
        return True

    def __eq__(self, other: Any) -> bool:
        return isinstance(other, MatchSpace) and np.array_equal(self.lengths, other.lengths)

    def __repr__(self) -> str:
        return f"MatchSpace(lengths={self.lengths.tolist()})"


class BatchedMatchSpace(spaces.Dict):
    """``MatchSpace`` batched for vector envs: each key batched, frames sampled in range."""

    def __init__(self, space: MatchSpace, n: int) -> None:
        self.lengths = space.lengths
        self.n = int(n)
        super().__init__({k: batch_space(v, n) for k, v in space.spaces.items()})

    def sample(self, mask: dict[str, Any] | None = None, probability: dict[str, Any] | None = None) -> dict[str, Any]:
        out = super().sample(mask=mask, probability=probability)
        if mask is None and probability is None:
            rng = self.spaces["frame"].np_random
            out["frame"] = np.floor(rng.random(self.n) * self.lengths[out["reference"]]).astype(out["frame"].dtype)
        return out

    def contains(self, x: Any) -> bool:
        """True when every sub-env's action is one that ``step()`` accepts (optional keys may be left out)."""
        try:
            for action in _iterate_batched(self, x):
                parse_action(action, self.lengths)
        except InvalidActionError:
            return False
        return True


@batch_space.register(MatchSpace)
def _batch_match_space(space: MatchSpace, n: int = 1) -> BatchedMatchSpace:
    return BatchedMatchSpace(space, n)


@iterate.register(BatchedMatchSpace)
def _iterate_batched(space: BatchedMatchSpace, items: Any) -> list[dict[str, Any]]:
    """Split a batched action into the sub-envs' actions, keeping only the keys given.

    Gymnasium's Dict version reads every key of the space, so a batch without the
    optional ``abstain`` / ``confidence`` failed with ``KeyError`` in vector envs.
    """
    if not isinstance(items, Mapping):
        raise InvalidActionError(f"a batched action must be a dict of arrays, got {type(items).__name__}")
    unknown = set(items) - ACTION_KEYS
    if unknown:
        raise InvalidActionError(f"action has unknown key(s) {sorted(unknown)}; known: {sorted(ACTION_KEYS)}")
    keys = [k for k in space.spaces if items.get(k) is not None]
    if not keys:
        raise InvalidActionError(f"a batched action needs at least one of {sorted(ACTION_KEYS)}, got {items!r}")
    columns = []
    for k in keys:
        v = np.asarray(items[k])
        if v.ndim == 0 or v.shape[0] != space.n:
            raise InvalidActionError(f"batched action {k!r} must have {space.n} rows (one per sub-env), got shape {v.shape}")
        columns.append(v)
    return [{k: col[i] for k, col in zip(keys, columns)} for i in range(space.n)]


def match_action(reference: int, frame: int, confidence: float | None = None, *, abstain: bool = False) -> dict[str, Any]:
    """An action answering "reference ``reference``, frame ``frame``" (optionally abstaining
    but still naming the best guess, which the PR curve uses)."""
    action: dict[str, Any] = {"abstain": int(bool(abstain)), "reference": int(reference), "frame": int(frame)}
    if confidence is not None:
        action["confidence"] = np.array(min(1.0, max(0.0, float(confidence))), dtype=np.float32)
    return action


def abstain_action() -> dict[str, Any]:
    """An action that abstains without a guess."""
    return {"abstain": 1}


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

    Termination after the last frame of the episode (the end of the test run, or
    `episode_length` frames). The registered spec's `max_episode_steps` is
    `MAX_EPISODE_STEPS` (100,000), a cap no test run reaches, so `gym.make` truncates
    only beyond it. Stepping a finished episode raises `gymnasium.error.ResetNeeded`;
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
    `metadata["render_fps"]`; needs a display, else the constructor raises a ValueError
    saying so; `SDL_VIDEODRIVER=dummy` gives a hidden window).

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
    `confidence` (NaN if none), `error_m` (NaN if no guess), `correct`, `has_match`,
    `outcome`. On the last step the observation is the answered frame again.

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
            _check_display()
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
        _check_config(merged)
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
        if self._real is not None:
            from functools import partial

            from aligner.truth import judge_one, truth_errors

            from .realdata import truth_for

            gt = truth_for(self._real, run.name, self.map.names, self.tolerance_m)
            frames, errors, has_match = gt.true_frame.T.copy(), truth_errors(gt), gt.has_true_match()
            judge = partial(judge_one, gt)
        test: dict[str, Any] = {
            "run": run,
            "s": _readonly(s.copy()),
            "truth_frame": _readonly(frames),
            "truth_error": _readonly(errors),
            "has_match": _readonly(has_match),
            "judge": judge,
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
            raise ResetNeeded("The episode has ended (terminated=True): call reset() before step()")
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
            "confidence": confidence,
            "error_m": error,
            "correct": bool(correct),
            "has_match": has_match,
            "outcome": outcome,
        }
        self._last = decision
        terminated = j + 1 >= self._end
        if terminated:
            self._done = True
        else:
            self._j = j + 1
        info = self._obs_info()
        info["decision"] = dict(decision)
        if self.render_mode == "human":
            self._render_human()
        return self._observation(), float(reward), terminated, False, info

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
        import pygame

        frame = self._render_frame()
        h, w = frame.shape[:2]
        if self._window is None:
            pygame.display.init()
            pygame.display.set_caption("PlaceMatch-v0")
            self._window = pygame.display.set_mode((w, h))
            self._clock = pygame.time.Clock()
        elif self._window.get_size() != (w, h):
            self._window = pygame.display.set_mode((w, h))
        self._window.blit(pygame.surfarray.make_surface(np.ascontiguousarray(frame.swapaxes(0, 1))), (0, 0))
        pygame.event.pump()
        pygame.display.flip()
        self._clock.tick(self.metadata["render_fps"])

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
        import cv2

        t = self._test
        d = self._last
        j = d["test_frame"] if d is not None else self._j
        h, w = self.frame_shape[:2]
        # small frames are enlarged (nearest neighbour) so that the labels stay legible
        up = max(1, int(np.ceil(RENDER_MIN_HEIGHT / h)))

        h, w = h * up, w * up

        def panel(img: np.ndarray) -> np.ndarray:
            return cv2.resize(img, (w, h), interpolation=cv2.INTER_NEAREST) if up > 1 else img.copy()

        blank = np.full((h, w, 3), 40, np.uint8)
        test_panel = panel(self._test_image(j))
        if d is not None and d["reference"] >= 0:
            ref = d["reference"]
            chosen = panel(self.map.frame(ref, d["frame"]))
        else:
            ref, chosen = int(np.argmin(t["truth_error"][j])), blank.copy()
        true_frame = int(t["truth_frame"][j, ref])
        true_panel = panel(self.map.frame(ref, true_frame))

        scale = h / 480
        thick = max(1, int(round(scale * 2)))

        def label(img: np.ndarray, lines: list[str], colour: tuple[int, int, int] = (255, 255, 255)) -> np.ndarray:
            step = int(22 * scale) + 4
            cv2.rectangle(img, (0, 0), (w, step * len(lines) + 4), (0, 0, 0), -1)
            for k, text in enumerate(lines):
                cv2.putText(img, text, (4, step * (k + 1)), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, thick, cv2.LINE_AA)
            return img

        label(test_panel, [f"test {t['run'].name} #{j}", f"s = {t['s'][j]:.1f} m"])
        if d is None:
            label(chosen, ["no answer yet"])
        elif d["reference"] < 0:
            label(chosen, ["abstained", d["outcome"]], (200, 200, 200))
        else:
            colour = (80, 255, 80) if d["correct"] else (255, 80, 80)
            verb = "guess (abstained)" if d["abstain"] else "chosen"
            label(chosen, [f"{verb} {self.map.names[ref]} #{d['frame']}", f"error {d['error_m']:.1f} m  {d['outcome']}"], colour)
        label(true_panel, [f"true {self.map.names[ref]} #{true_frame}", f"off by {t['truth_error'][j, ref]:.1f} m"])
        return np.concatenate([test_panel, chosen, true_panel], axis=1)


# --------------------------------------------------------------------------- helpers


def parse_action(action: Any, lengths: Sequence[int], names: Sequence[str] | None = None) -> tuple[int, int, int, float]:
    """Check an action against references of ``lengths`` frames: ``(abstain, reference,
    frame, confidence)``, -1 / NaN for what is left out; :class:`InvalidActionError` with
    the reason otherwise. ``step()`` and ``MatchSpace.contains()`` both use it, so they agree."""
    if not isinstance(action, Mapping):
        raise InvalidActionError(
            f"action must be a dict with keys 'reference', 'frame' (and optional 'abstain', 'confidence'), "
            f"got {type(action).__name__}: {action!r}"
        )
    unknown = set(action) - ACTION_KEYS
    if unknown:
        raise InvalidActionError(f"action has unknown key(s) {sorted(unknown)}; known: {sorted(ACTION_KEYS)}")
    abstain = _scalar_int(action.get("abstain", 0), "abstain", 2)
    has_ref, has_frame = action.get("reference") is not None, action.get("frame") is not None
    if has_ref != has_frame or (not abstain and not has_ref):
        raise InvalidActionError(f"a match needs both 'reference' and 'frame' (only abstaining may omit them); got {action!r}")
    ref = frame = -1
    if has_ref:
        ref = _scalar_int(action["reference"], "reference", len(lengths))
        frame = _scalar_int(action["frame"], "frame", int(max(lengths)))
        if frame >= lengths[ref]:
            name = f"{names[ref]!r} " if names is not None else ""
            raise InvalidActionError(
                f"action frame {frame} is past the end of reference {ref} ({name}has "
                f"{lengths[ref]} frames, 0..{lengths[ref] - 1})"
            )
    confidence = math.nan
    if action.get("confidence") is not None:
        c = np.asarray(action["confidence"])
        if c.shape != () or c.dtype.kind not in "fiu":
            raise InvalidActionError(f"action confidence must be a scalar number, got shape {c.shape} dtype {c.dtype}")
        confidence = float(c)
        if not 0.0 <= confidence <= 1.0:
            raise InvalidActionError(f"action confidence {confidence} is outside [0, 1]")
    return abstain, ref, frame, confidence


def _check_config(c: Mapping[str, Any]) -> None:
    """Reject bad configuration values, naming the key (cheap: nothing is loaded)."""
    if c["obs_type"] not in OBS_TYPES:
        raise ValueError(f"obs_type {c['obs_type']!r} must be one of {OBS_TYPES}")
    if c["start"] not in START_MODES:
        raise ValueError(f"start {c['start']!r} must be one of {START_MODES}")
    n = c["episode_length"]
    if n is not None and (isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1):
        raise ValueError(f"episode_length {n!r} must be a positive integer or None")
    t = c["tolerance_m"]
    if isinstance(t, bool) or not (isinstance(t, (int, float)) and math.isfinite(t) and t >= 0):
        raise ValueError(f"tolerance_m {t!r} must be a finite number >= 0")
    for name in ("reward_correct", "reward_wrong", "reward_abstain"):
        value = c[name]
        if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise ValueError(f"{name} {value!r} must be a finite number")
    seed = c["scenario_seed"]
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"scenario_seed {seed!r} must be an integer")
    if not isinstance(c["progress"], bool):
        raise ValueError(f"progress {c['progress']!r} must be True or False")
    if c["descriptor_conf"] is not None and not isinstance(c["descriptor_conf"], Mapping):
        raise ValueError(f"descriptor_conf {c['descriptor_conf']!r} must be a dict or None")


def _check_display() -> None:
    """render_mode="human" needs somewhere to draw: fail before any work if there is none."""
    if os.environ.get("SDL_VIDEODRIVER") in ("dummy", "offscreen"):
        return  # a hidden window, on purpose
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ValueError("render_mode 'human' needs a display (DISPLAY and WAYLAND_DISPLAY are unset); "
                         "use render_mode='rgb_array', or set SDL_VIDEODRIVER=dummy for a hidden window")
    try:
        import pygame  # noqa: F401  (highway-env brings it)
    except ImportError as e:
        raise ValueError(f"render_mode 'human' needs pygame ({e}); use render_mode='rgb_array'") from e


def _scalar_int(value: Any, key: str, n: int) -> int:
    v = np.asarray(value)
    if v.shape != ():
        raise InvalidActionError(f"action {key} must be a scalar, got shape {v.shape}: {value!r}")
    if v.dtype.kind == "b" and key == "abstain":
        return int(v)
    if v.dtype.kind not in "iu":
        raise InvalidActionError(f"action {key} must be an integer, got {v.dtype}: {value!r}")
    i = int(v)
    if not 0 <= i < n:
        raise InvalidActionError(f"action {key} {i} is out of range 0..{n - 1}")
    return i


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
    "MAX_EPISODE_STEPS",
    "OUTCOMES",
]
