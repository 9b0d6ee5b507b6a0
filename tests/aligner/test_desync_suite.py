"""The desynchronised suite (issue: alignment that needs no tuning), measured on real and
generated runs with the defaults: re-timed Gardens Point walks and the desynchronised
iiith-like / stlucia-like presets. See :mod:`placeenv.desync_suite` and docs/RESULTS.md."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from placeenv import desync_suite as ds

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def rows(gardens_point: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, float]]:
    cases = ds.gardens_point_cases(ds.gardens_point_descriptors(gardens_point))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("PLACEMATCH_CACHE", str(tmp_path_factory.mktemp("desync-cache")))
        cases += ds.generated_cases()
    out = {c.name: ds.run_case(c) for c in cases}
    for name, s in ds.summarise(out).items():
        print(name, {k: round(v, 3) if isinstance(v, float) else v for k, v in s.items()})
    return out


def test_suite_covers_every_retiming_and_both_presets(rows):
    assert len(ds.GRID) >= 24
    names = set(rows)
    for test, _ in ds.GARDENS_POINT_PAIRS:
        for v in ("double_speed", "half_speed", "stop_and_go", "variable_speed", "offset"):
            assert f"gp:{test}:{v}" in names
    assert {"gen:iiith-like", "gen:stlucia-like"} <= names


# The previous round's default (the velocity chain) on the suite it was built on: its claims
# still hold for it. The default (global) is measured on the longer, held-out suite of
# tests/aligner/test_global.py (placematch suite); here it loses to the velocity chain on
# the 200-frame stop-and-go (20-frame holds) and fast-varying re-timings (docs/RESULTS.md).


def test_velocity_default_is_never_below_nearest_neighbour_in_its_band(rows):
    for name, r in rows.items():
        assert r["velocity_default"] >= r["nearest_band"], name


def test_default_beats_the_dag_baseline_on_average(rows):
    assert np.mean([r["default"] for r in rows.values()]) > np.mean([r["dag"] for r in rows.values()])


def test_velocity_default_is_far_above_every_paper_setting_and_above_the_best_in_hindsight(rows):
    # Measured (docs/RESULTS.md): the velocity default's suite mean is 0.968; the best single
    # hand-set setting, picked in hindsight on this very suite, 0.954 (velocity, eta 2);
    # the best of the paper's and the exact graph's 16 settings below 0.55.
    mean = {s: np.mean([r[s] for r in rows.values()]) for s in (f"{f} eta={e} k={k}" for f, e, k in ds.GRID)}
    mean_default = np.mean([r["velocity_default"] for r in rows.values()])
    assert mean_default > max(v for s, v in mean.items() if not s.startswith("velocity")) + 0.3
    assert mean_default >= max(mean.values())


def test_velocity_default_is_within_3_points_of_the_best_hand_set_setting_on_every_case(rows):
    for name, s in ds.summarise(rows).items():
        assert s["velocity_gap"] >= -0.03, (name, s)


def test_default_is_far_above_the_papers_settings_and_the_dag_on_this_suite_too(rows):
    mean = lambda key: np.mean([r[key] for r in rows.values()])
    paper = max(mean(f"{f} eta={e} k={k}") for f, e, k in ds.GRID if f != "velocity")
    assert mean("default") > paper + 0.3 and mean("default") > mean("dag") + 0.2


def test_the_papers_settings_collapse_on_desynchronised_runs(rows):
    # the reason for the new default: a fixed window around the diagonal cannot follow
    # a run at another speed (double speed, offset), whatever eta
    for name in ("gp:day_left:double_speed", "gp:day_left:offset"):
        assert rows[name]["paper eta=0.01 k=5"] < 0.3 and rows[name]["default"] > 0.9
