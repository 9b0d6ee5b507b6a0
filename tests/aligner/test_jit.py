"""aligner.jit: when the compiled kernels run and when their numpy twins (the same bits)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from aligner import jit

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture
def fresh(monkeypatch):
    """auto mode, nothing rented, numba's start-up not paid (this process's state restored after)."""
    monkeypatch.setattr(jit._State, "mode", "auto")
    monkeypatch.setattr(jit._State, "rented", 0.0)
    monkeypatch.setattr(jit._State, "started", False)
    return jit


@pytest.mark.skipif(not jit.installed(), reason="needs numba")
def test_auto_rents_the_twins_until_the_rent_reaches_numbas_start_up(fresh):
    assert not fresh.wanted(0.1)
    fresh.rent(0.5)
    assert not fresh.wanted(0.1)
    assert fresh.wanted(fresh.START_UP_SECONDS - 0.5)  # the rent paid plus this call reach the price
    fresh.rent(0.6)
    assert fresh.wanted(0.0)


@pytest.mark.skipif(not jit.installed(), reason="needs numba")
def test_a_call_bigger_than_the_start_up_compiles_at_once_and_so_does_every_later_one(fresh):
    assert fresh.wanted(2 * fresh.START_UP_SECONDS)
    assert not fresh.wanted(0.01)  # nothing loaded yet
    fresh._State.started = True  # a module was compiled: start-up paid
    assert fresh.wanted(0.0)


def test_never_and_always(fresh):
    with fresh.using("never"):
        assert not fresh.available() and not fresh.wanted(1e9)
        with fresh.compiling():  # forcing cannot turn on what the user turned off
            assert not fresh.wanted(1e9)
    with fresh.using("always"):
        assert fresh.wanted(0.0) == fresh.installed()
    assert fresh.mode() == "auto"


@pytest.mark.skipif(not jit.installed(), reason="needs numba")
def test_compiling_forces_this_thread_only(fresh):
    import threading

    seen = []
    with fresh.compiling():
        assert fresh.wanted(0.0)
        t = threading.Thread(target=lambda: seen.append(fresh.wanted(0.0)))
        t.start()
        t.join()
    assert seen == [False]
    assert not fresh.wanted(0.0)


def test_a_bad_mode_is_named():
    with pytest.raises(jit.JitError, match="'sometimes'"):
        jit.set_mode("sometimes")
    env = {**os.environ, "PLACEMATCH_JIT": "fast", "PYTHONPATH": ROOT}
    env.pop("PLACEMATCH_NO_JIT", None)
    done = subprocess.run([sys.executable, "-c", "import aligner.jit"], env=env, capture_output=True, text=True)
    assert done.returncode != 0 and "PLACEMATCH_JIT must be one of auto, always, never, got 'fast'" in done.stderr


_ALIGN = """
import hashlib, json, sys
import numpy as np
from aligner.align import align
rng = np.random.default_rng(0)
route = rng.standard_normal((260, 400)).astype(np.float32)
def run(frames):
    return route[frames] + 0.3 * rng.standard_normal((len(frames), 400)).astype(np.float32)
test = run(np.arange(0, 200))
refs = [run(np.round(np.arange(0, 250) * 0.8).astype(int)), run(np.minimum(np.arange(0, 180) * 1.3, 259).astype(int))]
res = align(test, refs)
digest = hashlib.sha256(np.ascontiguousarray(res.best_frame).tobytes() + np.ascontiguousarray(res.local_frame).tobytes()
                        + np.ascontiguousarray(res.score).tobytes()).hexdigest()
print(json.dumps({"numba": "numba" in sys.modules, "digest": digest}))
"""


@pytest.mark.skipif(not jit.installed(), reason="needs numba")
def test_a_small_job_never_loads_numba_and_gets_the_compiled_bits():
    """The default (auto) aligns a 200-frame test against two references with the twins
    only, numba never imported, and its matches are byte for byte the compiled kernels'."""
    out = {}
    for mode in ("auto", "always"):
        env = {**os.environ, "PLACEMATCH_JIT": mode, "PYTHONPATH": ROOT}
        env.pop("PLACEMATCH_NO_JIT", None)
        done = subprocess.run([sys.executable, "-c", _ALIGN], env=env, capture_output=True, text=True, cwd=ROOT)
        assert done.returncode == 0, done.stderr[-2000:]
        out[mode] = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["auto"]["numba"] is False
    assert out["always"]["numba"] is True
    assert out["auto"]["digest"] == out["always"]["digest"]


@pytest.mark.skipif(not jit.installed(), reason="needs numba")
def test_the_twins_time_is_counted_and_a_long_job_switches_to_the_kernels(fresh):
    """Twin calls add their time to the rent; once it reaches the start-up the next call
    compiles (the kernels' module is then compiled: every later call too)."""
    from aligner import kernels

    rng = np.random.default_rng(1)
    u = rng.random((1, 60, 9))
    pen = rng.random((1, 59, 3))
    delta = np.zeros(59, dtype=np.int64)
    ds = np.arange(3)
    want = kernels.velocity_chain_numpy(u, delta, ds, pen)
    got = kernels.velocity_chain(u, delta, ds, pen)
    assert fresh._State.rented > 0 and not fresh._State.started
    fresh.rent(fresh.START_UP_SECONDS)
    again = kernels.velocity_chain(u, delta, ds, pen)
    assert fresh._State.started and hasattr(kernels._velocity_chain_jit, "py_func")
    for a, b in ((want, got), (want, again)):
        assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
