"""Scenarios: a :mod:`scenes` preset rendered with a seed at a frame size, cached on disk.

Without overrides a scenario is exactly :func:`placeenv.scenario.ensure_scenario`'s entry
(shared with the environment and the demo); with overrides (fewer frames, other runs, ...)
it gets its own cache entry keyed by the full generator configuration. :data:`SCENARIOS`
holds the experiments' scales ("quick" for tests, "report" for docs/RESULTS.md).
"""
from __future__ import annotations

import copy
import fcntl
import os
import shutil
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from scenes.dataset import DATASET_FILE, Dataset, load_dataset

from .errors import ExperimentError, _digest

#: The scenarios the experiments run on, by scale. "quick" ones are the presets shrunk to
#: test size (96x72, a few hundred metres: seconds to render); "report" ones are the presets
#: at full length at 128x96 (HOG then has the paper's ~32 cells across). Tolerances follow
#: the paper's, in frames: Nordland +-1 image (2.5 m per frame -> 3 m), Gardens Point +-3
#: images and St Lucia's 15 m at ~5 m per frame (~3 frames -> 6 m at our ~2 m per frame).
SCENARIOS: dict[str, dict[str, dict[str, Any]]] = {
    "quick": {
        # IIIT-H-like stop-and-go, 200 m, references noon (near the test's condition) and winter (far)
        "iiith-like": {
            "preset": "iiith-like", "seed": 0, "size": [96, 72], "tolerance_m": 6.0,
            "overrides": {"route": {"length": 200.0}, "speed": {"stops_per_km": 6.0},
                          "runs": {"morning": None, "dusk": None,
                                   "winter": {"condition": {"preset": "winter", "dynamic_seed": 5},
                                              "camera": {"jitter_seed": 5}}}},
        },
        # the same street with all four times of day and a night run: four references
        "iiith-like-4refs": {
            "preset": "iiith-like", "seed": 0, "size": [96, 72], "tolerance_m": 6.0,
            "overrides": {"route": {"length": 200.0}, "speed": {"stops_per_km": 6.0},
                          "runs": {"night": {"condition": {"preset": "night", "dynamic_seed": 5},
                                             "camera": {"jitter_seed": 5}}}},
        },
        "nordland-like": {"preset": "nordland-like", "seed": 0, "size": [96, 72], "tolerance_m": 3.0,
                          "overrides": {"route": {"length": 300.0}}},
    },
    "report": {
        "nordland-like": {"preset": "nordland-like", "seed": 0, "size": [128, 96], "tolerance_m": 3.0},
        "iiith-like": {"preset": "iiith-like", "seed": 0, "size": [128, 96], "tolerance_m": 6.0},
        # St Lucia-like with a sixth run (mid-morning), so the test has five references as in Fig. 7b
        "stlucia-like": {
            "preset": "stlucia-like", "seed": 0, "size": [128, 96], "tolerance_m": 6.0,
            "references": ["0845", "1000", "1100", "1210", "1410"],
            "overrides": {"runs": {"1100": {"condition": {"preset": "day", "sun_elevation_deg": 50.0,
                                                          "sun_azimuth_deg": 140.0, "dynamic_seed": 6},
                                            "camera": {"jitter_seed": 6}}}},
        },
    },
}


def scenarios(scale: str, *names: str) -> dict[str, dict[str, Any]]:
    """Deep copies of named entries of :data:`SCENARIOS` (for the scripts' configurations)."""
    return {n: copy.deepcopy(SCENARIOS[scale][n]) for n in names}


def scenario_plan(scenario: Mapping[str, Any]) -> tuple[dict[str, Any], Any]:
    """A scenario spec ``{"preset", "seed", "size", "overrides"}`` checked and completed, and its plan.

    The plan (:func:`placeenv.scenario.scenario_config`: preset + seed + size + overrides,
    resolved once by :func:`scenes.plan.resolve`) is what the generator gets; ``None`` for
    a ready ``{"dataset": folder}``.

    Raises:
        ExperimentError: unknown keys or preset, bad seed, size or override (before anything renders).
    """
    if not isinstance(scenario, Mapping):
        raise ExperimentError(f"scenario must be a dict with a 'preset', got {scenario!r}")
    known = {"preset", "seed", "size", "overrides", "dataset"}
    unknown = set(scenario) - known
    if unknown:
        raise ExperimentError(f"scenario: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
    out = {"preset": None, "seed": 0, "size": None, "overrides": {}, "dataset": None, **copy.deepcopy(dict(scenario))}
    if out["dataset"] is not None:
        if out["preset"] is not None:
            raise ExperimentError("scenario: give either 'dataset' (a folder) or 'preset', not both")
        if not (Path(out["dataset"]) / DATASET_FILE).is_file():
            raise ExperimentError(f"scenario: dataset folder {out['dataset']} has no {DATASET_FILE}")
        return out, None
    from placeenv.scenario import scenario_config

    seed = out["seed"]
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ExperimentError(f"scenario: seed must be an integer, got {seed!r}")
    if not isinstance(out["overrides"], Mapping):
        raise ExperimentError(f"scenario: overrides must be a dict, got {out['overrides']!r}")
    try:
        plan = scenario_config(out["preset"], int(seed), out["size"], copy.deepcopy(dict(out["overrides"])))
    except ValueError as e:  # ScenarioError, or the part at fault naming the bad override
        raise ExperimentError(f"scenario: {e}") from None
    return out, plan


def check_scenario(scenario: Mapping[str, Any]) -> dict[str, Any]:
    """A scenario spec checked and completed (see :func:`scenario_plan`)."""
    return scenario_plan(scenario)[0]


def scenario_generator_config(scenario: Mapping[str, Any]) -> Any:
    """The full :mod:`scenes` generator configuration of a scenario spec: its frozen plan."""
    return scenario_plan(scenario)[1]


def _path(s: Mapping[str, Any], plan: Any) -> Path:
    if s["dataset"] is not None:
        return Path(s["dataset"])
    from placeenv.scenario import cache_root, scenario_entry_dir

    if not s["overrides"]:
        return scenario_entry_dir(plan, s["preset"], int(s["seed"]), s["size"])
    return cache_root() / "experiments" / "scenarios" / f"{s['preset']}-seed{int(s['seed'])}-{_digest(plan)}"


def scenario_path(scenario: Mapping[str, Any]) -> Path:
    """The folder a scenario's dataset is (or will be) in, without generating anything."""
    return _path(*scenario_plan(scenario))


def is_rendered(scenario: Mapping[str, Any]) -> bool:
    """The scenario's dataset is complete on disk (nothing to render)."""
    return (scenario_path(scenario) / DATASET_FILE).is_file()


def scenario_dataset(scenario: Mapping[str, Any], *, workers: int | None = None, progress: bool = True) -> Dataset:
    """The dataset of a scenario spec, generated into the cache on first use.

    ``{"dataset": folder}`` loads a ready dataset instead (e.g. one written by hand).
    """
    s, plan = scenario_plan(scenario)  # resolved once, here; the generator gets the plan
    if s["dataset"] is not None:
        return load_dataset(Path(s["dataset"]))
    from placeenv.scenario import ensure_scenario

    if not s["overrides"]:
        return load_dataset(ensure_scenario(s["preset"], int(s["seed"]), s["size"], progress=progress, plan=plan))
    final = _path(s, plan)
    if not (final / DATASET_FILE).is_file():
        final.parent.mkdir(parents=True, exist_ok=True)
        with open(final.with_name(final.name + ".lock"), "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # one process renders, the others wait and reuse it
            try:
                if not (final / DATASET_FILE).is_file():
                    from scenes.generate import main as generate

                    partial = final.with_name(final.name + ".partial")  # resumable: runs are atomic
                    out = Path(generate(plan, partial, workers=workers, progress=progress))
                    if not (out / DATASET_FILE).is_file():
                        raise ExperimentError(f"scenario {s['preset']!r}: the generator wrote no {DATASET_FILE}")
                    if final.exists():
                        shutil.rmtree(final)
                    os.replace(out, final)
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)
    return load_dataset(final)
