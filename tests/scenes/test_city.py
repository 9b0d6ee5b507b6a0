"""The synthetic city: seeded and byte-identical, exact truth, bad configurations refused."""
from __future__ import annotations

import hashlib

import numpy as np
import pytest

from scenes import city


def _digest(folder) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def test_same_seed_same_bytes_other_seed_other_bytes(tmp_path):
    a = city.generate({"test_frames": 3000, "seed": 5}, tmp_path / "a")
    b = city.generate({"test_frames": 3000, "seed": 5}, tmp_path / "b")
    c = city.generate({"test_frames": 3000, "seed": 6}, tmp_path / "c")
    da, db, dc = _digest(a), _digest(b), _digest(c)
    assert da == db
    assert set(da) == {"city.json", "test.npy", "test.positions.npy"} | {f"ref{i}{s}" for i in range(4)
                                                                          for s in (".npy", ".positions.npy")}
    assert da["test.npy"] != dc["test.npy"]
    # nothing half-written is left beside the files
    assert not [p for p in a.iterdir() if p.name.startswith(".")]


def test_truth_coverage_detour_and_appearance(tmp_path):
    conf = {"test_frames": 4000, "seed": 2}
    out = city.generate(conf, tmp_path / "city")
    test, refs, tpos, rpos = city.load(out)
    full = city.check_conf(conf)
    assert test.shape == (4000, full["dim"]) and test.dtype == np.float32
    # the detour: a stretch with no place, after which the run is skip_m further on
    off = ~np.isfinite(tpos)
    a, n = int(full["detour"]["at"] * 4000), int(full["detour"]["share"] * 4000)
    assert off.sum() == n and off[a:a + n].all()
    assert tpos[a + n] - tpos[a - 1] == pytest.approx(full["detour"]["skip_m"], abs=3.0)
    on = tpos[np.isfinite(tpos)]
    assert (np.diff(tpos[:a]) >= 0).all() and (np.diff(tpos[a + n:]) >= 0).all()
    # each reference covers its share of the route, in order
    route = float(on.max())
    for (s0, s1), p in zip(full["coverage"], rpos):
        assert p[0] == pytest.approx(s0 * route) and p[-1] == pytest.approx(s1 * route, rel=1e-6)
        assert (np.diff(p) >= 0).all()
    # same place, other run: nearer in descriptor space than another place (the field is
    # a place's), yet not the same descriptor (the condition changes appearance)
    j = 500
    k = int(np.argmin(np.abs(rpos[0] - tpos[j])))
    far = int(np.argmin(np.abs(rpos[0] - (tpos[j] + 200))))
    cen = lambda x: (x - x.mean()) / np.linalg.norm(x - x.mean())  # noqa: E731
    t, r, f = (cen(np.asarray(v, np.float64)) for v in (test[j], refs[0][k], refs[0][far]))
    assert t @ r > t @ f + 0.2
    assert not np.allclose(test[j], refs[0][k], atol=0.1)


def test_accuracy_counts_places_and_abstentions():
    tpos = np.array([0.0, 1.0, np.nan, 3.0])
    rpos = [np.array([0.0, 1.0, 2.0, 3.0])]
    right = city.accuracy(np.array([0, 0, -1, 0]), np.array([0, 1, -1, 3]), np.array([True, True, False, True]), tpos, rpos)
    assert right["accuracy"] == 1.0
    wrong = city.accuracy(np.array([0, 0, 0, 0]), np.array([3, 1, 2, 0]), np.array([True, True, True, True]), tpos, rpos,
                          tolerance_m=1.0)
    assert wrong["accuracy"] == 0.25


@pytest.mark.parametrize("conf, word", [
    ({"test_frames": 10}, "test_frames"),
    ({"dim": 0}, "dim"),
    ({"speed_range": [2.0, 1.0]}, "speed_range"),
    ({"coverage": [[0.5, 0.2]], "references": 1}, "coverage"),
    ({"detour": {"at": 1.5}}, "detour"),
    ({"colour": 1}, "unknown"),
])
def test_bad_configurations_refused_by_name(conf, word, tmp_path):
    with pytest.raises(city.CityError, match=word):
        city.generate(conf, tmp_path / "x")
    assert not (tmp_path / "x").exists()
