"""The DAG shortest-path baseline (Naseer et al. 2014): exact path, hidden nodes, interface."""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from aligner.baselines import BaselineError, run_baseline
from aligner.baselines.dag import auto_hidden_cost, shortest_path


def _brute(cost: np.ndarray, v_max: int, hidden: float) -> float:
    m, n = cost.shape
    best = np.inf
    for path in itertools.product(range(n), repeat=m):
        d = np.diff(path)
        if ((d < 0) | (d > v_max)).any():
            continue
        best = min(best, float(np.minimum(cost[np.arange(m), path], hidden).sum()))
    return best


def test_shortest_path_is_exact_on_tiny_matrices():
    rng = np.random.default_rng(0)
    for _ in range(60):
        m, n = int(rng.integers(1, 5)), int(rng.integers(1, 6))
        cost = rng.random((m, n))
        v, h = int(rng.integers(1, 3)), float(rng.random())
        frame, matched = shortest_path(cost, v, h)
        d = np.diff(frame)
        assert ((d >= 0) & (d <= v)).all()
        got = np.where(matched, cost[np.arange(m), frame], h).sum()
        assert got == pytest.approx(_brute(cost, v, h))


def test_hidden_nodes_cross_a_stretch_with_no_match():
    m = n = 30
    cost = np.full((m, n), 0.9)
    cost[np.arange(m), np.arange(m)] = 0.1
    cost[10:15] = 0.95  # these queries match nothing
    frame, matched = shortest_path(cost, 4, hidden=0.5)
    assert not matched[10:15].any() and matched[:10].all() and matched[15:].all()
    np.testing.assert_array_equal(frame[15:], np.arange(15, 30))
    assert auto_hidden_cost(cost) == pytest.approx(0.9)


def test_dag_baseline_follows_a_double_speed_run():
    rng = np.random.default_rng(1)
    place = np.cumsum(rng.normal(size=(200, 32)), axis=0)
    ref = (place + rng.normal(size=place.shape)).astype(np.float32)
    idx = np.arange(0, 200, 2)
    test = (place[idx] + rng.normal(size=(100, 32))).astype(np.float32)
    m = run_baseline("dag", test, [ref])
    assert m.method == "dag" and m.info["v_max"] == 4
    ok = np.abs(m.best_frame - idx) <= 2
    assert ok.mean() > 0.9
    with pytest.raises(BaselineError, match="v_max"):
        run_baseline("dag", test, [ref], {"v_max": 0})
    with pytest.raises(BaselineError, match="hidden_cost"):
        run_baseline("dag", test, [ref], {"hidden_cost": float("nan")})
