"""Issue 14 on a 2-worker LocalCluster (processes): generation byte-identical to the local
pool, a worker killed mid-task, a sweep interrupted and resumed, batch localisation."""
from __future__ import annotations

import copy
import os
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from placematch_io.execution import Executor

from execution_helpers import FRAMES, files, small_conf

ROOT = Path(__file__).resolve().parents[2]


def test_generation_on_the_cluster_is_byte_identical_to_the_local_pool(cluster, address, local_dataset, tmp_path):
    from scenes.generate import main

    with Executor(scheduler=address) as ex:
        out = Path(main(small_conf(), tmp_path / "ds", progress=False, executor=ex))
        assert ex.last_counts == {"ran": 8, "cached": 0}  # 4 runs x 2 blocks of 40 frames: one task each
    got, want = files(out), files(local_dataset)
    assert len([f for f in want if f.endswith(".png")]) == 4 * FRAMES
    assert got.keys() == want.keys()
    assert [f for f in want if got[f] != want[f]] == []


def _worker_pids(ex: Executor) -> dict[str, int]:
    return ex.client.run(os.getpid)


def test_a_worker_killed_mid_task_and_the_dataset_still_complete_and_identical(cluster, address, local_dataset,
                                                                              tmp_path):
    from scenes.generate import main

    out = tmp_path / "ds"
    before = _worker_pids(cluster)
    assert len(before) == 2
    with Executor(scheduler=address) as ex:
        box: dict = {}
        t = threading.Thread(target=lambda: box.update(out=main(small_conf(), out, progress=False, executor=ex)))
        t.start()
        # a block is being rendered: its first frames are on disk, the rest not yet
        deadline = time.time() + 60
        victim = None
        while victim is None:
            assert t.is_alive() and time.time() < deadline, "no frame appeared"
            busy = {w for w, keys in ex.client.processing().items() if keys}
            frames = [p for p in out.glob(".*.partial/frames/*.png") if not p.name.startswith(".")]
            if frames and busy:
                victim = sorted(busy)[0]
            time.sleep(0.005)
        partial_when_killed = len(frames)
        os.kill(before[victim], signal.SIGKILL)
        t.join(120)
        assert not t.is_alive()
    assert partial_when_killed < 4 * FRAMES  # killed mid-generation, not after it
    with pytest.raises(ProcessLookupError):
        os.kill(before[victim], 0)  # that worker process is gone ...
    got, want = files(Path(box["out"])), files(local_dataset)
    assert got.keys() == want.keys()  # ... and every frame and manifest is there, no temporary left
    assert [f for f in want if got[f] != want[f]] == []


def _kmax(local_dataset: Path):
    sys.path.insert(0, str(ROOT / "scripts"))
    from placeenv.experiments import kmax

    conf = copy.deepcopy(kmax.confs["quick"])
    conf["scenarios"] = {"demo": {"dataset": str(local_dataset), "tolerance_m": 6.0}}
    conf["k_max"], conf["pr_k_max"] = [1, 5, 10], [1, 10]
    return kmax, conf


class StopAfter(Executor):
    """An executor whose client is interrupted (as by Ctrl-C) once ``n`` results have come in."""

    def __init__(self, n: int, **kw) -> None:
        super().__init__(**kw)
        self.n = n

    def as_completed(self, *a, **kw):
        for i, item in enumerate(super().as_completed(*a, **kw)):
            if i == self.n:
                raise KeyboardInterrupt
            yield item


def test_a_sweep_interrupted_resumes_running_only_the_missing_tasks(cluster, address, local_dataset, tmp_path,
                                                                    monkeypatch):
    monkeypatch.setenv("PLACEMATCH_CACHE", str(tmp_path / "cache"))
    kmax, conf = _kmax(local_dataset)
    kmax.main(copy.deepcopy(conf), tmp_path / "local", workers=2, progress=False)  # the reference: the local pool
    cache = tmp_path / "cluster" / ".task-cache"
    with StopAfter(3, scheduler=address) as ex:
        with pytest.raises(KeyboardInterrupt):
            kmax.main(copy.deepcopy(conf), tmp_path / "cluster", progress=False, executor=ex)
        # Ctrl-C cancelled the sweep's tasks on the cluster, this client still connected
        deadline = time.time() + 10
        while any(ex.client.processing().values()):
            assert time.time() < deadline, ex.client.processing()
            time.sleep(0.05)
    done = len(list(cache.rglob("*.pkl")))
    assert not (tmp_path / "cluster" / "kmax.csv").exists()  # no table from a stopped sweep
    assert not list(cache.rglob(".*"))  # only whole results
    with Executor(scheduler=address) as ex:
        rows = kmax.main(copy.deepcopy(conf), tmp_path / "cluster", progress=False, executor=ex)
        counts = ex.last_counts
    total = len(rows)  # one row per task: (maxflow, nearest, independent) x 4 k_max
    assert total == 12 and 3 < done < total
    assert counts == {"ran": total - done, "cached": done}  # only the missing tasks ran
    assert len(list(cache.rglob("*.pkl"))) == total
    for f in ("kmax.csv", "kmax.md", "table1.md"):
        assert (tmp_path / "cluster" / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f


def test_localise_three_test_runs_equals_three_align_calls(cluster, address, local_dataset, tmp_path, capsys):
    from placeenv.cli import main as cli

    (tmp_path / "map").mkdir()
    (tmp_path / "map" / "day").symlink_to(local_dataset / "day")
    tests = ["dusk", "winter", "night"]
    args = ["--no-plot", "--formulation", "paper", "--k-max", "8"]
    assert cli(["localise", "--map", str(tmp_path / "map"), "--test", str(local_dataset), "--out",
                str(tmp_path / "loc"), "--scheduler", address, *args]) == 0
    for run in tests:
        assert cli(["align", "--test", str(local_dataset / run / "frames"), "--ref",
                    str(local_dataset / "day" / "frames"), "--out", str(tmp_path / "align" / run), *args]) == 0
        a, b = tmp_path / "align" / run / "matches.csv", tmp_path / "loc" / run / "matches.csv"
        assert a.read_bytes() == b.read_bytes(), run
    import csv

    rows = list(csv.DictReader((tmp_path / "loc" / "summary.csv").open()))
    assert sorted(r["test"] for r in rows) == sorted(tests)
    assert all(int(r["frames"]) == FRAMES and int(r["best from day"]) == int(r["matched"]) for r in rows)
    assert (tmp_path / "loc" / "summary.md").read_text().count("\n") == 2 + len(tests)
