"""The suite's long generated sources: wiring, exact truth, the cache's reuse and refusals, determinism.

The full family renders 3 x 3,000 frames; these tests render a tiny version of the same
preset (a few dozen frames a run, in this process) into their own cache folder.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from aligner import suite
from placeenv import suite_sources
from placeenv.suite_sources import FAMILIES, SourceError

TINY = {"preset": "long-route", "overrides": {"frames": 24, "size": [80, 60], "route": {"length": 300.0}},
        "small_size": (64, 32)}


def _render(cache: Path, monkeypatch: pytest.MonkeyPatch, family: dict | None = None) -> Path:
    monkeypatch.setenv("PLACEMATCH_CACHE", str(cache))
    monkeypatch.setitem(FAMILIES, "long-route", family or TINY)
    return suite_sources.ensure_family("long-route", workers=1, progress=False)


@pytest.fixture(scope="module")
def tiny_cache(tmp_path_factory):
    """One tiny render of the long-route family, shared by the tests that only read it."""
    cache = tmp_path_factory.mktemp("suite-cache")
    with pytest.MonkeyPatch.context() as mp:
        _render(cache, mp)
    return cache


@pytest.fixture
def tiny(tiny_cache, monkeypatch):
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tiny_cache))
    monkeypatch.setitem(FAMILIES, "long-route", TINY)
    return suite_sources.entry_dir("long-route")


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*.png"))}


def test_the_long_route_preset_is_three_synchronised_runs_of_3000_frames():
    from scenes.generate import plan_runs
    from scenes.presets import get_preset

    conf = get_preset("long-route")
    plans = plan_runs(conf)
    # aligner.suite lists the runs without importing the renderer: the preset's, in its order
    assert [p.name for p in plans] == list(suite.GENERATED["generated"]) == list(suite.GENERATED["generated64"])
    assert set(suite.GENERATED) == set(suite_sources.GENERATED) <= set(suite.SOURCES)
    assert len({json.dumps(p.condition, sort_keys=True) for p in plans}) == 3  # three conditions
    for p in plans:
        assert len(p.poses) == 3000
        np.testing.assert_array_equal(p.poses[:, 2], plans[0].poses[:, 2])  # frame j: the same place in every run
    assert np.all(np.diff(plans[0].poses[:, 2]) > 2.0)  # a car moving on: every frame a new place


def test_generated_sources_build_cases_of_both_halves_with_exact_truth(tiny):
    rec = json.loads((tiny / suite_sources.SOURCE_FILE).read_text())
    assert rec["seed"] == 0 and rec["config"]["frames"] == 24 and rec["frames"] == {"day": 24, "dusk": 24, "winter": 24}
    cases = suite.build_cases(("generated", "generated64"), seeds=(0, 1), kinds=("sync", "double", "detour", "multi_ref"))
    assert {c.source for c in cases} == {"generated", "generated64"}
    assert {c.half for c in cases} == {"tuning", "check"}
    assert {(c.test_run, c.ref_runs[0]) for c in cases if c.kind == "sync"} == {
        ("day", "winter"), ("winter", "dusk"), ("dusk", "day")}
    # the runs are synchronised: frame j shows the same place in every run, so indexing keeps the truth exact
    from scenes.dataset import load_dataset

    for variant in ("native", "64x32"):
        ds = load_dataset(tiny / variant)
        np.testing.assert_array_equal(ds["day"].s, ds["winter"].s)
    for c in cases:
        truth = c.truth()
        for i, idx in enumerate(c.ref_index):
            ok = truth[i] >= 0
            assert ok.any()
            assert (idx[truth[i][ok]] == c.test_index[ok]).all() or c.kind == "multi_ref", c.name
    store = suite.DescriptorStore()
    native, small = store.get("generated", "day", "hog"), store.get("generated64", "day", "hog")
    assert native.shape[0] == small.shape[0] == 24 and native.shape[1] != small.shape[1]  # two sizes, same frames
    from aligner.sequences import load_sequence

    assert load_sequence(suite.run_folder("generated64", "dusk")).images.shape[1:3] == (32, 64)
    assert load_sequence(suite.run_folder("generated", "dusk")).images.shape[1:3] == (60, 80)


def test_the_cache_is_reused_without_rendering(tiny, monkeypatch):
    import scenes.generate

    before = (tiny / suite_sources.SOURCE_FILE).stat().st_mtime_ns

    def no_render(*a, **k):
        raise AssertionError("rendered again")

    monkeypatch.setattr(scenes.generate, "main", no_render)
    assert suite_sources.ensure_family("long-route", progress=False) == tiny
    assert suite_sources.variant_dir("generated64", progress=False) == tiny / "64x32"
    # a reworded description determines no frame: the entry stays current
    monkeypatch.setitem(FAMILIES, "long-route", {**TINY, "overrides": {**TINY["overrides"], "description": "reworded"}})
    assert suite_sources.ensure_family("long-route", progress=False) == tiny
    assert (tiny / suite_sources.SOURCE_FILE).stat().st_mtime_ns == before


def test_same_seed_same_bytes_and_a_stale_cache_rebuilt_or_refused(tiny, tmp_path, monkeypatch):
    again = _render(tmp_path / "other", monkeypatch)
    for variant in ("native", "64x32"):
        a, b = _digests(tiny / variant), _digests(again / variant)
        assert len(a) == 3 * 24 and a == b  # every PNG byte-identical
    t = suite.DescriptorStore().get("generated64", "winter", "hog")
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tiny.parent.parent))
    np.testing.assert_array_equal(t, suite.DescriptorStore().get("generated64", "winter", "hog"))

    # another seed: the cached entry is stale and replaced by the new render
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "other"))
    old = json.loads((again / suite_sources.SOURCE_FILE).read_text())["digest"]
    reseeded = {**TINY, "overrides": {**TINY["overrides"], "seed": 5}}
    rebuilt = _render(tmp_path / "other", monkeypatch, reseeded)
    rec = json.loads((rebuilt / suite_sources.SOURCE_FILE).read_text())
    assert rebuilt == again and rec["digest"] != old and rec["seed"] == 5
    assert _digests(rebuilt / "native") != _digests(tiny / "native")
    assert not any(p.name.startswith(".long-route.") and p.is_dir() for p in rebuilt.parent.iterdir())

    # stale again (back to seed 0), but holding a file placematch did not write: refused, nothing deleted
    monkeypatch.setitem(FAMILIES, "long-route", TINY)
    (rebuilt / "native" / "day" / "notes.txt").write_text("mine")
    with pytest.raises(SourceError, match="notes.txt"):
        suite_sources.ensure_family("long-route", workers=1, progress=False)
    assert (rebuilt / "native" / "day" / "notes.txt").read_text() == "mine"
    assert json.loads((rebuilt / suite_sources.SOURCE_FILE).read_text())["seed"] == 5
    (rebuilt / "native" / "day" / "notes.txt").unlink()
    frame = rebuilt / "64x32" / "dusk" / "frames" / "000003.png"
    frame.write_bytes(frame.read_bytes() + b"x")  # a frame edited since: not ours any more
    with pytest.raises(SourceError, match="000003.png"):
        suite_sources.ensure_family("long-route", workers=1, progress=False)


def test_bad_source_and_run_names_are_refused_naming_them(tiny, tmp_path, capsys):
    with pytest.raises(suite.SuiteError, match="unknown source 'generatd'.*generated64"):
        suite.build_cases(("generatd",))
    with pytest.raises(SourceError, match="unknown generated source 'gardens'"):
        suite_sources.variant_dir("gardens")
    with pytest.raises(SourceError, match="no run 'night'.*day, dusk, winter"):
        suite_sources.run_folder("generated", "night")
    from placeenv.cli import main

    with pytest.raises(SystemExit) as e:
        main(["suite", "--sources", "generated,generatd", "--out", str(tmp_path / "o")])
    assert e.value.code == 2 and "unknown source 'generatd'" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_suite_command_runs_a_generated_source_and_records_its_provenance(tiny, tmp_path):
    from placeenv.cli import main

    out = tmp_path / "out"
    assert main(["suite", "--sources", "generated64", "--kinds", "sync,double", "--methods", "nearest", "--no-plot",
                 "--out", str(out)]) == 0
    record = json.loads((out / "suite.json").read_text())
    assert {r["half"] for r in record["rows"]} == {"tuning", "check"}
    assert all(r["case"].startswith("generated64/") for r in record["rows"])
    gen = record["generated"]["generated64"]
    assert gen["seed"] == 0 and gen["size"] == [64, 32] and gen["folder"] == str(tiny / "64x32")
    assert gen["digest"] == suite_sources.record("long-route")["digest"]


def test_a_cache_folder_placematch_did_not_write_is_refused_before_rendering(tmp_path, monkeypatch):
    import scenes.generate

    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path))
    monkeypatch.setitem(FAMILIES, "long-route", TINY)
    monkeypatch.setattr(scenes.generate, "main", lambda *a, **k: pytest.fail("rendered"))
    mine = tmp_path / "suite" / "long-route"
    mine.mkdir(parents=True)
    (mine / "thesis.tex").write_text("mine")
    with pytest.raises(SourceError, match=r"suite/long-route, which placematch did not write"):
        suite_sources.ensure_family("long-route", workers=1)
    assert (mine / "thesis.tex").read_text() == "mine"
