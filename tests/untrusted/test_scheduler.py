"""Issue 25, item 6: a --scheduler address that answers but is not Dask is refused within
10 s, and a cluster without workers is reported after a stated wait, not waited on forever."""
from __future__ import annotations

import http.server
import logging
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from placematch_io.execution import ExecutionError, Executor

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def http_server():
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.SimpleHTTPRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield f"tcp://127.0.0.1:{server.server_address[1]}"
    finally:
        server.shutdown()
        server.server_close()


def test_an_http_server_as_scheduler_is_refused_in_seconds(http_server):
    t0 = time.perf_counter()
    with pytest.raises(ExecutionError, match=rf"--scheduler {http_server}: .*not a Dask scheduler"):
        with Executor(scheduler=http_server, connect_timeout=2):
            pass
    assert time.perf_counter() - t0 < 4


def test_the_cli_refuses_an_http_server_within_10_s(http_server, tmp_path):
    (tmp_path / "map" / "a").mkdir(parents=True)
    t0 = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "placeenv.cli", "generate", "demo", "--out", str(tmp_path / "ds"),
                        "--scheduler", http_server, "--no-progress"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT)})
    took = time.perf_counter() - t0
    assert p.returncode == 2 and "not a Dask scheduler" in p.stderr and "Traceback" not in p.stderr
    assert took < 10, took  # the default timeout, start-up included


def test_a_cluster_without_workers_is_reported_after_the_stated_wait(monkeypatch, capsys):
    from distributed import LocalCluster

    monkeypatch.setenv("PLACEMATCH_WORKER_WAIT", "1.5")
    with LocalCluster(n_workers=0, processes=True, dashboard_address=None, silence_logs=logging.ERROR) as cluster:
        t0 = time.perf_counter()
        with pytest.raises(ExecutionError, match=r"the cluster has no workers after 1.5 s; start some with `dask worker"):
            with Executor(scheduler=cluster.scheduler_address):
                pass
        assert time.perf_counter() - t0 < 10
    assert "has no workers yet; waiting up to 1.5 s" in capsys.readouterr().err


def test_the_task_cache_unpickles_only_the_users_own_private_entries(tmp_path):
    from placematch_io.execution import TaskCache

    cache = TaskCache(tmp_path / "cache")
    key = cache.key(len, [1, 2])
    cache.put(key, {"result": 1})
    assert cache.get(key) == (True, {"result": 1})
    assert (tmp_path / "cache").stat().st_mode & 0o777 == 0o700
    # a planted entry in a folder others may write: never unpickled (a miss, recomputed)
    marker = tmp_path / "PWNED"
    evil = b"cbuiltins\nopen\n(" + pickle_str(marker) + b"S'w'\ntR."
    cache.path(key).write_bytes(evil)
    (tmp_path / "cache").chmod(0o777)
    assert cache.get(key) == (False, None) and not marker.exists()
    if os.geteuid() == 0:
        (tmp_path / "cache").chmod(0o700)
        os.chown(cache.path(key), 65534, 65534)  # another user's file
        assert cache.get(key) == (False, None) and not marker.exists()


def pickle_str(path: Path) -> bytes:
    return b"S'" + str(path).encode() + b"'\n"
