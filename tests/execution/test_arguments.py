"""``--workers`` / ``--scheduler``: errors named and raised before any work; the local pool
never imports Dask; the per-task cache's keys."""
from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from placematch_io.execution import ExecutionError, Executor, TaskCache, check_scheduler, shared

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("workers", [0, -1, True, 1.5, "2"])
def test_workers_must_be_a_positive_integer(workers):
    with pytest.raises(ExecutionError, match=r"--workers must be >= 1"):
        Executor(workers=workers)


def test_workers_beside_a_scheduler_address_is_refused():
    with pytest.raises(ExecutionError, match=r"--workers and --scheduler tcp://127.0.0.1:8786 both given"):
        Executor(workers=2, scheduler="127.0.0.1:8786")
    assert Executor(workers=2, scheduler="local").workers == 2  # sizes the LocalCluster


@pytest.mark.parametrize("address, message", [
    ("", "must be 'local' or a Dask scheduler address"),
    ("localhost", "is not a scheduler address"),  # no port
    ("tcp://host:port", "is not a scheduler address"),
    ("ftp://host:8786", "is not a scheduler address"),
    ("tcp://127.0.0.1:70000", "port 70000 is not in 1..65535"),
])
def test_bad_scheduler_addresses_are_named(address, message):
    with pytest.raises(ExecutionError, match=message):
        Executor(scheduler=address)


def test_scheduler_address_forms():
    assert check_scheduler("127.0.0.1:8786") == "tcp://127.0.0.1:8786"
    assert check_scheduler("tls://sched.example:8786") == "tls://sched.example:8786"
    assert check_scheduler(" local ") == "local"
    assert check_scheduler(None) is None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_is_an_error_naming_it_on_entering():
    ex = Executor(scheduler=f"tcp://127.0.0.1:{_free_port()}", connect_timeout=1)
    with pytest.raises(ExecutionError, match=r"--scheduler tcp://127.0.0.1:\d+: no Dask scheduler answered"):
        ex.__enter__()


def _frames(folder: Path, n: int) -> None:
    import cv2
    import numpy as np

    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        cv2.imwrite(str(folder / f"{i:06d}.png"), rng.integers(0, 255, (36, 48, 3), dtype=np.uint8))


#: a scheduler that does not answer is refused after this many seconds (not the default 10)
ENV = {"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin", "PLACEMATCH_SCHEDULER_TIMEOUT": "1"}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "placeenv.cli", *args], capture_output=True, text=True, timeout=120,
                          cwd=ROOT, env=ENV)


@pytest.mark.parametrize("flags, message", [
    (["--workers", "0"], "--workers must be >= 1"),
    (["--workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "both given"),
    (["--scheduler", "nowhere"], "is not a scheduler address"),
    (["--scheduler", "tcp://127.0.0.1:{port}"], "no Dask scheduler answered"),
])
def test_commands_refuse_bad_execution_flags_with_exit_2_before_any_work(tmp_path, flags, message):
    flags = [f.format(port=_free_port()) for f in flags]
    gen = _cli("generate", "demo", "--out", str(tmp_path / "gen"), "--frames", "2", "--size", "48x36", *flags)
    assert gen.returncode == 2 and message in gen.stderr, gen.stderr
    assert not (tmp_path / "gen").exists()  # nothing made, not even the output folder
    for run in ("map/a", "test/b"):
        _frames(tmp_path / run, 6)
    loc = _cli("localise", "--map", str(tmp_path / "map"), "--test", str(tmp_path / "test"), "--out",
               str(tmp_path / "loc"), *flags)
    assert loc.returncode == 2 and message in loc.stderr, loc.stderr
    assert not (tmp_path / "loc").exists()
    exp = subprocess.run([sys.executable, str(ROOT / "scripts" / "ablate_kmax.py"), "--conf", "quick", "--out",
                          str(tmp_path / "exp"), *flags], capture_output=True, text=True, timeout=120, cwd=ROOT,
                         env=ENV)
    assert exp.returncode == 2 and message in exp.stderr, exp.stderr
    assert not (tmp_path / "exp").exists()


def test_localise_names_a_map_without_runs(tmp_path):
    (tmp_path / "empty").mkdir()
    r = _cli("localise", "--map", str(tmp_path / "empty"), "--test", str(tmp_path / "empty"), "--out",
             str(tmp_path / "o"))
    assert r.returncode == 2 and f"--map {tmp_path / 'empty'}: no run in it" in r.stderr
    assert not (tmp_path / "o").exists()


def test_help_and_the_local_pool_never_import_dask():
    code = ("import sys\nfrom placeenv.cli import main\n"
            "for cmd in ('generate', 'localise'):\n"
            "    try:\n        main([cmd, '--help'])\n    except SystemExit:\n        pass\n"
            "from placematch_io.execution import Executor\n"
            "with Executor(workers=2) as ex:\n    assert ex.map(abs, [-1, -2, 3], progress=False) == [1, 2, 3]\n"
            "print(sorted(m for m in ('dask', 'distributed') if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT, env=ENV)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "[]"


def _add_shared(x: int) -> int:
    return x + shared()["offset"]


def test_local_pool_sends_shared_data_and_keeps_task_order():
    with Executor(workers=2) as ex:
        assert ex.map(_add_shared, range(6), shared={"offset": 10}, progress=False) == list(range(10, 16))


def test_task_cache_keys_change_with_the_task_the_context_and_the_code(tmp_path):
    a = TaskCache(tmp_path, context={"eta": 0.01}, code="v1")
    key = a.key(_add_shared, ("s", 1, {"k": [1, 2]}))
    assert key == TaskCache(tmp_path, context={"eta": 0.01}, code="v1").key(_add_shared, ["s", 1, {"k": (1, 2)}])
    assert key != a.key(_add_shared, ("s", 2, {"k": [1, 2]}))
    assert key != TaskCache(tmp_path, context={"eta": 0.1}, code="v1").key(_add_shared, ("s", 1, {"k": [1, 2]}))
    assert key != TaskCache(tmp_path, context={"eta": 0.01}, code="v2").key(_add_shared, ("s", 1, {"k": [1, 2]}))
    assert a.get(key) == (False, None)
    a.put(key, {"row": 1.5})
    assert a.get(key) == (True, {"row": 1.5})
    with pytest.raises(ExecutionError, match="no stable hash"):
        a.key(_add_shared, object())


def test_scripts_imported_after_numpy_leave_the_blas_settings_alone():
    # a LocalCluster's workers take this process's BLAS settings from its environment; a
    # script that set them after numpy loaded (changing nothing here) made the workers'
    # costs round differently from the client's, and localise != align under xdist
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    code = (
        "import os, sys, importlib.util, numpy\n"
        "for v in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS'): os.environ.pop(v, None)\n"
        f"sys.path.insert(0, {str(root)!r})\n"
        "for name in ('experiment_speed', 'train_agent'):\n"
        f"    spec = importlib.util.spec_from_file_location(name, {str(root / 'scripts')!r} + '/' + name + '.py')\n"
        "    try:\n"
        "        spec.loader.exec_module(importlib.util.module_from_spec(spec))\n"
        "    except ImportError:\n"
        "        pass  # train_agent needs the [rl] extra; its environment lines run first\n"
        "print([v for v in ('OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS', 'MKL_NUM_THREADS') if v in os.environ])\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
