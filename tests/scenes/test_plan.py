"""The configuration is resolved once, at the entrance, into a frozen plan that nothing re-merges."""
from __future__ import annotations

import copy
import json
import pickle

import pytest

from scenes import camera, generate, plan, presets, speed, world
from scenes.frozen import Frozen
from scenes import route as route_mod
from scenes.route import Route


@pytest.mark.parametrize("name", presets.available())
def test_plan_is_the_presets_configuration_byte_for_byte(name):
    # dataset.json and the scenario caches' keys are the JSON of the configuration: unchanged by the plan
    p = plan.resolve(name, {"seed": 3})
    assert json.dumps(p, sort_keys=True) == json.dumps(presets.get_preset(name, {"seed": 3}), sort_keys=True)
    assert [s.name for s in p.run_specs] == list(p["runs"])


def test_plan_is_read_only_and_resolving_it_again_is_a_no_op():
    p = plan.resolve("demo")
    with pytest.raises(TypeError, match="read-only"):
        p["seed"] = 1
    with pytest.raises(TypeError, match="read-only"):
        p["world"]["buildings"]["density"] = 0.0
    with pytest.raises(TypeError, match="read-only"):
        p.run_specs[0].camera.update(height=9.0)
    assert plan.resolve(p) is p
    assert copy.deepcopy(p) is p
    back = pickle.loads(pickle.dumps(p))  # what the rendering workers receive
    assert back == p and back.run_specs == p.run_specs and isinstance(back["world"], Frozen)


def test_bad_input_fails_at_the_entrance_naming_it():
    with pytest.raises(ValueError, match="no-such"):
        plan.resolve("no-such-preset")
    with pytest.raises(ValueError, match="runs.night.camera.heigth"):
        plan.resolve("demo", {"runs": {"night": {"camera": {"heigth": 1.0}}}})
    with pytest.raises(generate.GenerateError, match="run 'night'"):
        plan.resolve("demo", {"runs": {"night": {"condition": {"preset": "nope"}}}})
    with pytest.raises(generate.GenerateError, match="overrides go with a preset name"):
        plan.resolve(presets.get_preset("demo"), {"seed": 1})


def test_nothing_downstream_of_the_plan_merges_defaults_again(monkeypatch):
    calls = {"camera": 0, "world": 0, "condition": 0, "speed": 0}

    def counting(key, fn):
        def wrapped(*args, **kwargs):
            calls[key] += 1
            return fn(*args, **kwargs)
        return wrapped

    monkeypatch.setattr(camera, "resolve_camera", counting("camera", camera.resolve_camera))
    monkeypatch.setattr(plan, "merge_world", counting("world", plan.merge_world))
    monkeypatch.setattr(world, "merge_config", counting("world", world.merge_config))
    monkeypatch.setattr(plan, "resolve_condition", counting("condition", plan.resolve_condition))
    monkeypatch.setattr(speed, "merge_config", counting("speed", speed.merge_config))
    p = plan.resolve("demo", {"frames": 3})
    runs = len(p["runs"])
    # the entrance: the dataset camera and each run's, the world once, each run's condition once
    assert calls == {"camera": 1 + runs, "world": 1, "condition": runs, "speed": 1 + sum(
        1 for r in p["runs"].values() if r["speed"] is not None)}
    before = dict(calls)
    route_defaults = dict(route_mod.ROUTE_DEFAULTS)
    monkeypatch.setattr(route_mod, "ROUTE_DEFAULTS", {})  # a Route built from the plan must not need them
    plans = generate.plan_runs(p)
    world.World(Route(p["route"], seed=p["seed"]), p["world"], seed=p["seed"])
    assert calls == before  # profiles, poses and the world read the plan as it is
    assert [r.name for r in plans] == list(p["runs"])
    monkeypatch.setattr(route_mod, "ROUTE_DEFAULTS", route_defaults)
    # and the plan gives the same runs as resolving the preset's raw configuration
    raw = generate.plan_runs(presets.get_preset("demo", {"frames": 3}))
    assert [r.record for r in raw] == [r.record for r in plans]
