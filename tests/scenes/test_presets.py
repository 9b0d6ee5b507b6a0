"""Presets, nested overrides and named conditions."""
from __future__ import annotations

import pytest

from scenes.conditions import CONDITIONS, ConditionError, resolve_condition
from scenes.generate import check_config
from scenes.presets import PRESETS, PresetError, get_preset


def test_the_named_presets_exist_and_check() -> None:
    assert {"nordland-like", "stlucia-like", "gardens-like", "iiith-like", "demo"} <= set(PRESETS)
    for name in PRESETS:
        conf = check_config(get_preset(name))
        assert conf["test"] in conf["runs"] and conf["description"]


def test_preset_characters() -> None:
    nord = get_preset("nordland-like")
    assert nord["synchronised"] and {"spring", "summer", "autumn", "winter"} <= set(nord["runs"])
    assert not get_preset("stlucia-like")["synchronised"]
    assert len({str(r["condition"]) for r in get_preset("stlucia-like")["runs"].values()}) >= 4
    gardens = get_preset("gardens-like")
    assert list(gardens["runs"]) == ["day_left", "day_right", "night_right"] and gardens["test"] == "night_right"
    assert gardens["speed"] == "walking"
    assert get_preset("iiith-like")["speed"]["kind"] == "stop_and_go"
    demo = get_preset("demo")
    refs = [r for r in demo["runs"] if r != demo["test"]]
    assert refs == ["day", "dusk", "winter"] and demo["test"] == "night"
    assert demo["runs"]["night"]["speed"] is not None and not demo["synchronised"]


def test_unknown_preset_lists_the_known_ones() -> None:
    with pytest.raises(PresetError) as e:
        get_preset("nordland")
    assert "nordland-like" in str(e.value) and "demo" in str(e.value)


@pytest.mark.parametrize("over, key", [
    ({"sise": [1, 2]}, "sise"),
    ({"world": {"trees": {"dens": 0.1}}}, "world.trees.dens"),
    ({"runs": {"day": {"camra": {}}}}, "runs.day.camra"),
    ({"runs": {"day": {"camera": {"fov": 60}}}}, "runs.day.camera.fov"),
])
def test_unknown_override_key_is_named(over: dict, key: str) -> None:
    with pytest.raises(PresetError, match=key.replace(".", r"\.")):
        get_preset("demo", over)


def test_overrides_merge_deeply_and_do_not_touch_the_preset() -> None:
    before = get_preset("demo")
    conf = get_preset("demo", {
        "size": [64, 48], "world": {"trees": {"density": 0.5}},
        "runs": {"dusk": None, "fog": {"condition": "fog"}, "day": {"condition": {"fog_density": 0.01}}},
    })
    assert conf["size"] == [64, 48]
    assert conf["world"]["trees"]["density"] == 0.5
    assert conf["world"]["trees"]["height"] == before["world"]["trees"]["height"]  # siblings kept
    assert list(conf["runs"]) == ["day", "winter", "night", "fog"]
    assert conf["runs"]["fog"]["camera"] == {} and conf["runs"]["fog"]["speed"] is None
    day = resolve_condition(conf["runs"]["day"]["condition"])
    assert day["fog_density"] == 0.01 and day["dynamic_seed"] == 1 and day["time"] == "day"
    assert get_preset("demo") == before and PRESETS["demo"] == before


def test_a_speed_of_another_kind_replaces_the_old_one() -> None:
    conf = get_preset("demo", {"speed": {"kind": "smooth", "min_speed": 3.0, "max_speed": 5.0}})
    assert conf["speed"] == {"kind": "smooth", "min_speed": 3.0, "max_speed": 5.0}
    conf = get_preset("demo", {"speed": {"speed": 4.0}})
    assert conf["speed"] == {"kind": "constant", "speed": 4.0}


def test_conditions_resolve_and_differ() -> None:
    night, day, winter = (resolve_condition(n) for n in ("night", "day", "winter"))
    assert night["lamps_on"] and night["headlight"] and not day["lamps_on"]
    assert night["sun_intensity"] < 0.1 * day["sun_intensity"]
    assert winter["foliage"] == 0 and winter["snow"] == 1 and day["snow"] == 0
    assert resolve_condition(night) == night  # resolving is idempotent
    custom = resolve_condition({"time": "dusk", "season": "autumn", "weather": "fog", "dynamic_seed": 3})
    assert custom["name"] == "dusk-autumn-fog" and custom["fog_density"] > day["fog_density"]
    assert set(CONDITIONS) >= {"day", "dusk", "night", "winter", "fog"}


@pytest.mark.parametrize("spec, word", [("midnight", "midnight"), ({"time": "tea"}, "tea"),
                                        ({"preset": "day", "fogg": 1}, "fogg"), ({"snow": 2.0}, "snow")])
def test_bad_condition_is_named(spec, word: str) -> None:
    with pytest.raises(ConditionError, match=word):
        resolve_condition(spec)
