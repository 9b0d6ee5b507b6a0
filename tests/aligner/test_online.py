"""The online forward DP (aligner.online) against the offline chain DP, and the online tracker."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from aligner.online import ForwardChain, OnlineError, filter_chain, forward_step, robust_stats
from aligner.velocity import chain_dp, chain_energy


@pytest.mark.parametrize("seed", range(6))
def test_filtering_equals_the_offline_chain_dp(seed: int) -> None:
    """With the whole reference in the beam, the forward DP's argmin after every frame is
    the last label of chain_dp's optimum over the frames so far, with its energy."""
    rng = np.random.default_rng(seed)
    m, n = int(rng.integers(2, 30)), int(rng.integers(5, 60))
    u = rng.standard_normal((m, n)) if seed % 2 else rng.integers(0, 3, (m, n)).astype(float)  # ties too
    v = rng.uniform(0, 3, m - 1)
    eta, d_max = float(rng.uniform(0, 2)), int(rng.integers(1, 6))
    chain = ForwardChain(n, eta, d_max, history=m)
    for j in range(m):
        chain.step(u[j], 0, float(v[j - 1]) if j else 0.0)
        off = chain_dp(u[: j + 1], np.zeros(j + 1, dtype=np.int64), v[:j], eta, d_max)
        assert chain.frame == off.labels[0, -1]
        assert chain.value == pytest.approx(off.value[0], rel=1e-12, abs=1e-9)
    frames, costs = chain.path()
    np.testing.assert_array_equal(frames, off.labels[0])  # the Viterbi path read back is the optimum
    np.testing.assert_array_equal(costs, u[np.arange(m), frames])
    assert chain_energy(frames, u, np.zeros(m, dtype=np.int64), v, eta, d_max) == pytest.approx(chain.value)
    again = filter_chain(u, v, eta, d_max)
    assert again.frame == chain.frame and again.value == chain.value


def test_a_beam_reaches_only_its_predecessors() -> None:
    prev = np.array([0.0, 5.0, 1.0])  # frames 10..12
    D, back = forward_step(prev, 10, np.zeros(6), 9, v=1.0, eta=1.0, d_max=2)  # frames 9..14
    assert np.isinf(D[0])  # frame 9: behind the whole previous beam (advance >= 0)
    # frame 11 from 10 (d=1, pen 0) = 0; frame 14 from 12 (d=2, pen 1) = 2; 15 unreachable
    assert D[2] == 0.0 and back[2] == 1 and D[5] == 2.0 and back[5] == 2
    chain = ForwardChain(20, 1.0, 2, history=3)
    chain.step(np.zeros(3), 0, 1.0)
    chain.step(np.zeros(3), 10, 1.0)  # a beam out of reach: no chain fits the bounds
    assert not np.isfinite(chain.value)


def test_config_errors_are_named() -> None:
    for kwargs, msg in ((dict(n=0, eta=1.0, d_max=2), "reference length"), (dict(n=5, eta=-1.0, d_max=2), "eta"),
                        (dict(n=5, eta=1.0, d_max=1, d_min=2), "d_min 2 > d_max 1"),
                        (dict(n=5, eta=1.0, d_max=2, history=0), "history")):
        with pytest.raises(OnlineError, match=msg):
            ForwardChain(**kwargs)
    chain = ForwardChain(5, 1.0, 2)
    with pytest.raises(OnlineError, match="inside the reference"):
        chain.step(np.zeros(3), 4, 1.0)
    with pytest.raises(OnlineError, match="NaN"):
        chain.step(np.array([0.0, np.nan]), 0, 1.0)
    with pytest.raises(OnlineError, match="non-empty"):
        filter_chain(np.zeros((0, 3)), 1.0, 1.0, 2)
    med, spread = robust_stats(np.array([[1.0, 2.0, 3.0, 100.0]]))
    assert med[0] == 2.5 and spread[0] == pytest.approx(1.4826)


def _route(seed: int = 0, n: int = 200, dim: int = 64) -> tuple[SimpleNamespace, np.ndarray]:
    """One reference of smoothly varying random descriptors (neighbours alike, like a route)."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n + 8, dim))
    ref = np.stack([x[i : i + 8].mean(axis=0) for i in range(n)]).astype(np.float32)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    return SimpleNamespace(stacked_descriptors=lambda: ref, offsets=np.array([0, n])), ref


def _noisy(ref: np.ndarray, frames: np.ndarray, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return ref[frames] + 0.08 * rng.standard_normal((len(frames), ref.shape[1])).astype(np.float32)


TRACKERS = ("OnlineTracker", "LoopTracker")


def _tracker(name: str):
    import placeenv.agents.tracker as tracker

    return getattr(tracker, name)


@pytest.mark.parametrize("impl", TRACKERS)
@pytest.mark.parametrize("lost_cost, within", [(None, 15 + 5), (-6.0, 10)])
def test_tracker_relocalises_after_a_teleport(lost_cost: float | None, within: int, impl: str) -> None:
    """Lost without a rule: the first periodic check (every 15 steps) finds the new place,
    a few frames later its chain holds only frames after the jump; with a lost rule
    (the newest frame's cost above -6; true matches here cost below -9, the best of a band of wrong frames -1 to -5) checks run from the jump on and the first with most
    of the window after the jump wins: back within one window."""
    route, ref = _route()
    truth = np.concatenate([np.arange(20, 80), np.arange(150, 199)])  # a jump of 70 frames at step 60
    tracker = _tracker(impl)(route, eta=1.0, window=10, relocalise_every=15, lost_cost=lost_cost)
    got, modes, rows = [], [], []
    for j, q in enumerate(_noisy(ref, truth, 1)):
        before = tracker.products
        res = tracker.step(q)
        got.append(int(res["frame"][0]))
        modes.append(res["modes"][0])
        rows.append(tracker.products - before)
    err = np.abs(np.array(got) - truth)
    assert (err[12:60] <= 1).all()  # tracked
    assert err[60] > 50  # the jump itself is missed ...
    back = 60 + int(np.flatnonzero(np.cumsum((err[60:] > 1)[::-1])[::-1] == 0)[0])  # from here on within 1
    # ... and found again by a whole-reference check
    assert back <= 60 + within and "relocalised" in modes[60 : back + 1]
    # a tracked step multiplies the sample and the band, never the whole reference
    tracked = [r for r, m in zip(rows, modes) if m == "track"]
    assert tracked and max(tracked) == tracker.sample_idx.size + 2 * tracker.half_width + 1 < len(ref)


@pytest.mark.parametrize("impl", TRACKERS)
def test_tracker_is_deterministic(impl: str) -> None:
    route, ref = _route(3)
    test = _noisy(ref, np.arange(0, 190, 1), 4)
    outs = []
    for _ in range(2):
        t = _tracker(impl)(route, eta=1.0, window=10, relocalise_every=20)
        outs.append([(int(r["frame"][0]), float(r["cost"][0]).hex(), r["modes"][0]) for r in map(t.step, test)])
    assert outs[0] == outs[1]


def _routes(lengths: tuple[int, ...], seed: int, dim: int = 48) -> tuple[SimpleNamespace, list[np.ndarray]]:
    """References of different lengths along one route (reference i sampled at its own speed)."""
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((max(lengths) * 2 + 8, dim))
    route = np.stack([x[i : i + 8].mean(axis=0) for i in range(len(x) - 8)])
    refs = [route[np.linspace(0, len(route) - 1, n).round().astype(int)] for n in lengths]
    stacked = np.concatenate(refs).astype(np.float32)
    stacked /= np.linalg.norm(stacked, axis=1, keepdims=True)
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    return SimpleNamespace(stacked_descriptors=lambda: stacked, offsets=offsets), [stacked[o:e] for o, e in zip(offsets[:-1], offsets[1:])]


def _run(tracker, test: np.ndarray) -> list[tuple]:
    out = []
    for q in test:
        r = tracker.step(q)
        out.append((r["frame"].tolist(), [float(c).hex() for c in r["cost"]], list(r["modes"]),
                    [p.tolist() for p in r["paths"]], [float(v).hex() for v in tracker.v]))
    return out


# (lengths, window, half_width, relocalise_every, lost_cost): a reference shorter than the
# band and than the sample, odd sample counts, a window past numpy's 8-way unrolled sum,
# checks every few steps and at every step
CASES = [((120, 90, 150), 10, 10, 7, None), ((60, 15, 80), 4, 3, 5, -3.0), ((200,), 12, 6, 50, -8.0),
         ((31, 45), 9, 10, 1, 0.0), ((100, 100), 1, 10, 3, None)]


@pytest.mark.parametrize("lengths, window, half_width, every, lost_cost", CASES)
def test_compiled_tracker_answers_as_the_loop_bit_for_bit(lengths, window, half_width, every, lost_cost) -> None:
    """Per step every reference's answer, window score (exact bits), mode, path and
    velocity of the compiled tracker equal the Python loop's (the tracker before it), on
    a test run that stops, speeds up and teleports so checks both keep and replace tracks."""
    from placeenv.agents.tracker import LoopTracker, OnlineTracker

    route, refs = _routes(lengths, sum(lengths) + window)
    n = min(lengths)
    rng = np.random.default_rng(window)
    frac = np.concatenate([np.linspace(0.05, 0.4, 40), np.full(8, 0.4), np.linspace(0.4, 0.6, 10), np.linspace(0.85, 0.95, 20)])
    test = np.stack([refs[int(rng.integers(len(refs)))][int(f * (n - 1))] for f in frac])
    test = test + 0.1 * rng.standard_normal(test.shape).astype(np.float32)
    kw = dict(eta=1.0, window=window, half_width=half_width, relocalise_every=every, lost_cost=lost_cost)
    loop, compiled = LoopTracker(route, **kw), OnlineTracker(route, **kw)
    want, got = _run(loop, test), _run(compiled, test)
    assert got == want
    modes = {m for step in want for m in step[2]}
    assert "global" in modes and {"checked", "relocalised"} & modes and ("track" in modes or every == 1), modes
    assert compiled.products == loop.products and compiled.relocalisations == loop.relocalisations > 0


def test_compiled_tracker_relocalises_where_the_loop_does() -> None:
    """The teleport run of the test above: both adopt the check's chain at the same steps."""
    from placeenv.agents.tracker import LoopTracker, OnlineTracker

    route, ref = _route(5)
    test = _noisy(ref, np.concatenate([np.arange(10, 70), np.arange(140, 190)]), 6)
    kw = dict(eta=1.0, window=10, relocalise_every=15, lost_cost=-6.0)
    want, got = _run(LoopTracker(route, **kw), test), _run(OnlineTracker(route, **kw), test)
    assert got == want and sum(step[2] == ["relocalised"] for step in got) >= 1


def test_compiled_helpers_repeat_numpy_and_python_arithmetic() -> None:
    """The kernels' median / spread, mean and velocity give numpy's and Python's bits."""
    from aligner.online import _np_mean, _robust, _velocity
    from placeenv.agents.tracker import D_MAX, LoopTracker

    rng = np.random.default_rng(0)
    scratch = np.zeros(700)
    for n in list(range(1, 40)) + [127, 128, 129, 200, 300]:
        x = rng.standard_normal(n) * 10 ** rng.uniform(-3, 3)
        assert _np_mean(x) == x.mean()  # numpy's pairwise sum, exactly
        med, spread = robust_stats(x[None])
        assert _robust(x, scratch) == (med[0], spread[0])
    route, _ = _route()
    loop = LoopTracker(route, eta=1.0, window=10)
    for k in range(1, 30):
        path = np.cumsum(rng.integers(0, 4, k))
        assert _velocity(path, k, 1.0, 0.5, D_MAX - 1.0, scratch) == loop._velocity(path)


def test_compiled_tracker_names_nan_input() -> None:
    from placeenv.agents.tracker import OnlineTracker

    route, ref = _route()
    t = OnlineTracker(route, eta=1.0, window=5)
    t.step(ref[3])
    with pytest.raises(OnlineError, match="NaN"):
        t.step(np.full(ref.shape[1], np.nan, dtype=np.float32))


_TWIN_RUN = """
import json, numpy as np
from types import SimpleNamespace
from aligner.kernels import HAVE_NUMBA
from placeenv.agents.tracker import OnlineTracker
rng = np.random.default_rng(11)
x = rng.standard_normal((260, 32))
route = np.stack([x[i : i + 8].mean(axis=0) for i in range(250)])
stacked = np.concatenate([route[::2][:110], route[5:95]]).astype(np.float32)
m = SimpleNamespace(stacked_descriptors=lambda: stacked, offsets=np.array([0, 110, 200]))
test = stacked[np.r_[10:60, 150:190]] + 0.1 * rng.standard_normal((90, 32)).astype(np.float32)
t = OnlineTracker(m, eta=1.0, window=8, relocalise_every=9, lost_cost=-4.0)
out = [(r["frame"].tolist(), [c.hex() for c in r["cost"].tolist()], r["modes"], [p.tolist() for p in r["paths"]])
       for r in map(t.step, test)]
print(json.dumps({"jit": HAVE_NUMBA, "out": out}))
"""


def test_compiled_tracker_equals_its_interpreted_twin() -> None:
    """The kernels run as plain Python (PLACEMATCH_NO_JIT=1, numba absent) give the
    compiled step's bits."""
    import contextlib
    import io
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "PLACEMATCH_NO_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", _TWIN_RUN], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0, out.stderr
    here = io.StringIO()
    with contextlib.redirect_stdout(here):
        exec(_TWIN_RUN, {})
    got, want = json.loads(out.stdout), json.loads(here.getvalue())
    assert not got["jit"]  # the subprocess ran the kernels interpreted
    got, want = got["out"], want["out"]
    assert got == want and len(want) == 90
    assert {"track", "checked"} <= {m for step in want for m in step[2]}


def test_map_arrays_are_never_another_maps(monkeypatch: pytest.MonkeyPatch) -> None:
    """The tracker's per-map arrays are cached for the env's one map. Keyed by id() alone,
    a map freed and another allocated at its address (CPython reuses it at once) got the old
    map's arrays: about half of these maps did, which made the tracker tests flaky. A new
    sample count or new offsets on the same map are a new entry too."""
    from placeenv.agents import tracker
    from placeenv.agents.tracker import _map_arrays

    for i in range(60):
        dim = 48 if i % 2 else 64
        stacked = np.random.default_rng(i).standard_normal((50, dim)).astype(np.float32)
        unit, rows, idx, *_ = _map_arrays(stacked, np.array([0, 50]), 10)
        assert rows.shape == (10, dim)
        np.testing.assert_allclose(unit[0], stacked[0] / np.linalg.norm(stacked[0]), rtol=1e-5)  # this map, not a freed one
        del stacked, unit, rows, idx
    # and when every map has the same id() (the allocator's choice, made certain here)
    monkeypatch.setattr(tracker, "id", lambda obj: 1, raising=False)
    for dim in (5, 6):
        assert _map_arrays(np.ones((50, dim), np.float32), np.array([0, 50]), 10)[1].shape == (10, dim)
    stacked = np.random.default_rng(0).standard_normal((50, 8)).astype(np.float32)
    assert _map_arrays(stacked, np.array([0, 50]), 10)[1].shape == (10, 8)
    assert _map_arrays(stacked, np.array([0, 50]), 5)[1].shape == (5, 8)
    assert _map_arrays(stacked, np.array([0, 20, 50]), 5)[2].shape == (2, 5)
