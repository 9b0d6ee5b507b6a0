"""Defects 2, 5 and part of 6 in `generate`: each run finalised as soon as its frames are
done, resume after kill -9 rendering only the missing frames, no orphan workers, frames
byte-identical for any worker count, a locked output folder, bounded route length, a full
disk reported as such, Ctrl-C as one line and exit code 130."""
from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import placematch_io
import scenes.generate as gen
from scenes.presets import get_preset

from reliability_helpers import ROOT, alive, children, run_cli

SIZE = "48x36"
FRAMES = 80  # per run: two blocks of 40, so a run finishes while the next is rendering


RUNS = {"winter": None, "dusk": None}  # the demo without two of its references: day and night
LENGTH = 140.0  # metres: enough for FRAMES frames of every run, half the demo's world to build


def _conf() -> dict:
    return get_preset("demo", {"size": [48, 36], "frames": FRAMES, "runs": RUNS, "route": {"length": LENGTH}})


def _files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def _start(out: Path, workers: int, frames: int = FRAMES, length: float = LENGTH, **kw) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "placeenv.cli", "generate", "demo", "--out", str(out), "--size", SIZE,
           "--frames", str(frames), "--workers", str(workers), "--no-progress", "--set", json.dumps({"runs": RUNS}),
           "--length", str(length)]
    return subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, **kw)


def _partial_frames(out: Path) -> list[Path]:
    # whole frames only: pathlib's "*" also matches a frame's hidden temporary (".000006.x.png"),
    # which a kill may leave behind and the resume removes
    return sorted(p for p in out.glob(".*.partial/frames/*.png") if not p.name.startswith("."))


def _wait_for(cond, proc: subprocess.Popen, seconds: float = 60) -> None:
    deadline = time.time() + seconds
    while not cond():
        assert proc.poll() is None, f"generate ended early: {proc.stderr.read()}"
        assert time.time() < deadline, "timed out"
        time.sleep(0.01)


def _identity(paths) -> dict[str, tuple[int, int]]:
    """``run/frame`` -> (inode, mtime) for frames of complete runs and of ``.<run>.partial`` folders."""
    def key(p: Path) -> str:
        run = p.parent.parent.name
        run = run[1:-len(".partial")] if run.endswith(".partial") else run
        return f"{run}/{p.name}"

    return {key(p): (p.stat().st_ino, p.stat().st_mtime_ns) for p in paths}


@pytest.fixture(scope="module")
def reference_dataset(tmp_path_factory) -> Path:
    """The same config rendered in one process, for byte comparisons."""
    return gen.main(_conf(), tmp_path_factory.mktemp("one") / "ds", workers=1, progress=False)


def test_kill_9_then_resume_renders_only_missing_frames_and_leaves_no_orphans(tmp_path, reference_dataset):
    out = tmp_path / "ds"
    proc = _start(out, workers=2)
    workers: set[int] = set()
    try:
        def first_run_done() -> bool:
            workers.update(children(proc.pid))
            return (out / "day" / "run.json").is_file()

        _wait_for(first_run_done, proc)
        # a run is finalised while others still render (not all at the end)
        total = 2 * FRAMES
        # partial frames first, then finished runs, counted by (run, frame): a run renamed
        # between the two globs is then seen twice and counted once, never missed
        partial = list(_partial_frames(out))
        done = list(out.glob("*/frames/*.png"))
        on_disk = len({(p.parent.parent.name.strip(".").removesuffix(".partial"), p.name) for p in [*partial, *done]})
        assert on_disk < total, "the first run appeared only when every frame was done"
        assert len(workers) >= 2, workers
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    # the kernel kills the workers with their parent: no orphans left rendering
    deadline = time.time() + 10
    while any(alive(p) for p in workers) and time.time() < deadline:
        time.sleep(0.05)
    assert not [p for p in workers if alive(p)], "orphan workers outlived the killed parent"

    kept = _identity([*out.glob("*/frames/*.png"), *_partial_frames(out)])
    assert not (out / "dataset.json").exists()
    missing = 2 * FRAMES - len(kept)
    assert missing > 0

    # the folder's lock goes with the last process holding it: on a loaded machine the
    # kernel may still be tearing one down (a resume then refuses, rightly); wait for it
    deadline = time.time() + 20
    while time.time() < deadline:
        try:
            with gen.output_lock(out):
                break
        except gen.GenerateError:
            time.sleep(0.1)
    resume = _start(out, workers=2)
    _, err = resume.communicate(timeout=120)
    assert resume.returncode == 0, err
    after = _identity(out.glob("*/frames/*.png"))
    # every frame on disk before the resume is the same file (same inode, untouched): only
    # the missing ones were rendered
    assert all(after[k] == v for k, v in kept.items())
    assert len([k for k in after if k not in kept]) == missing
    assert not list(out.glob(".*"))
    # and the whole dataset is byte-identical to one rendered by a single process
    a, b = _files(reference_dataset), _files(out)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []


def test_progress_moves_per_frame_with_two_workers(tmp_path, monkeypatch):
    import tqdm

    updates: list[int] = []

    class Bar:
        def __init__(self, *a, total=None, initial=0, **k):
            self.total, self.n = total, initial

        def update(self, n=1):
            updates.append(n)
            self.n += n

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            return False

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    conf = get_preset("demo", {"size": [32, 24], "frames": 30, "runs": RUNS, "route": {"length": LENGTH}})
    gen.main(conf, tmp_path / "ds", workers=2, progress=True)
    # one update per frame as the workers write them (the bar once sat at 0 % until the end);
    # a frame whose report is still queued when its block completes is counted with the block
    assert sum(updates) == 60 and updates.count(1) >= 40


def test_sky_does_not_depend_on_the_frames_rendered_before():
    # the 1-vs-2-worker difference (demo dusk 160-161, <= 1 grey level): the sky gradient
    # was cached under the pitch rounded to 1e-4, so frame 160 got frame 158's sky when the
    # same process had rendered 158, and its own in a fresh worker
    from scenes.render import SceneRenderer
    from scenes.world import World
    from scenes.route import Route

    conf = gen.check_config(get_preset("demo"))
    plan = {p.name: p for p in gen.plan_runs(conf)}["dusk"]
    pitches = plan.view[:, 6]
    assert round(float(pitches[158]), 4) == round(float(pitches[160]), 4) and pitches[158] != pitches[160]
    world = World(Route(conf["route"], seed=conf["seed"]), conf["world"], seed=conf["seed"])

    def frames(rows):
        scene = SceneRenderer(world, plan.condition, plan.camera, tuple(conf["size"]), seed=conf["seed"],
                              conf=conf["render"])
        return {int(r[0]): scene.render(r[1], r[2:5], r[5], r[6], r[7]) for r in rows}

    after_history = frames(plan.view[157:162])
    fresh = frames(plan.view[160:162])
    for j in (160, 161):
        assert np.array_equal(after_history[j], fresh[j]), f"frame {j} depends on what was rendered before"


def test_a_second_generate_into_the_same_folder_is_refused(tmp_path):
    out = tmp_path / "ds"
    out.mkdir()
    with gen.output_lock(out):
        p = run_cli("generate", "demo", "--out", str(out), "--size", SIZE, "--frames", "3", "--workers", "1",
                    "--no-progress")
        assert p.returncode == 2
        assert f"in use by pid {os.getpid()}" in p.stderr and "Traceback" not in p.stderr
        with pytest.raises(gen.GenerateError, match=f"in use by pid {os.getpid()}"):
            gen.main(get_preset("demo", {"size": [48, 36], "frames": 3}), out, workers=1, progress=False)
        assert sorted(p.name for p in out.iterdir()) == [gen.PID_FILE]  # nothing rendered, nothing deleted
    assert not list(out.iterdir())  # the lock's pid file goes with the lock
    gen.main(get_preset("demo", {"size": [48, 36], "frames": 3}), out, workers=1, progress=False)
    assert (out / "dataset.json").is_file()


@pytest.mark.parametrize("length, message", [
    ("inf", "finite number of metres"),
    ("1e7", "too long: at most 20000 m"),
    ("nan", "--length must be > 0"),
])
def test_route_length_is_bounded(tmp_path, length, message):
    out = tmp_path / "ds"
    p = run_cli("generate", "demo", "--out", str(out), "--length", length)
    assert p.returncode == 2 and message in p.stderr and "Traceback" not in p.stderr
    assert not out.exists()


def test_a_full_disk_while_writing_a_frame_is_named(tmp_path, monkeypatch):
    real_open = open

    def full(path, mode="r", *a, **k):
        if "w" in mode and str(path).endswith(".png"):
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return real_open(path, mode, *a, **k)

    monkeypatch.setattr(placematch_io, "open", full, raising=False)
    with pytest.raises(placematch_io.NoSpaceError, match=r"no space left on the device of .*000000\.png"):
        gen.main(get_preset("demo", {"size": [32, 24], "frames": 2}), tmp_path / "ds", workers=1, progress=False)


@pytest.fixture
def tiny_disk(tmp_path):
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(mnt)], capture_output=True).returncode:
        pytest.skip("cannot mount a small tmpfs here (needs root)")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def test_a_real_full_disk_says_no_space_left(tiny_disk, monkeypatch):
    # estimated before any work ...
    p = run_cli("generate", "demo", "--out", str(tiny_disk / "a"), "--size", "160x120", "--no-progress")
    assert p.returncode == 2 and "no space left" in p.stderr and "Traceback" not in p.stderr
    # ... and met while writing (the estimate switched off): named, never "libpng error"
    monkeypatch.setattr(gen, "check_disk_space", lambda *a: None)
    with pytest.raises(placematch_io.NoSpaceError, match="no space left on the device of"):
        gen.main(get_preset("demo", {"size": [160, 120], "frames": 20}), tiny_disk / "b", workers=1, progress=False)
    # the frames written before the disk filled are kept for the resume (as after a signal) ...
    assert list(gen.partial_runs(tiny_disk / "b")) and not (tiny_disk / "b" / "dataset.json").exists()
    assert not list((tiny_disk / "b").glob(".*.partial/frames/.*"))  # ... and no half-written temporary


def _catches(pid: int, signum: int) -> bool:
    """Has process ``pid`` a handler for ``signum`` (its SigCgt mask in /proc)?"""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("SigCgt:"):
            return bool(int(line.split()[1], 16) >> (signum - 1) & 1)
    return False


def _sigint_as_in_a_terminal() -> None:
    # a terminal's job starts with SIGINT at its default; a test process may have it ignored
    # (a background job of a non-interactive shell, some runners' workers), which the child
    # would inherit and keep (cli.main leaves an ignored SIGINT ignored): exit 0, not 130
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_exits_130_with_one_line_and_stops_the_workers(tmp_path):
    out = tmp_path / "ds"
    # its own process group, like a terminal's job; a run that cannot finish while the test
    # waits, however loaded the machine (1000 frames, as the SIGTERM test)
    proc = _start(out, workers=2, frames=1000, length=600.0, start_new_session=True,
                  preexec_fn=_sigint_as_in_a_terminal)
    workers: set[int] = set()
    try:
        def rendering() -> bool:
            workers.update(children(proc.pid))
            return len(_partial_frames(out)) >= 3 and bool(workers) and _catches(proc.pid, signal.SIGINT)

        _wait_for(rendering, proc)
        # the state, not the time: the whole group stopped, checked still rendering (its
        # handler installed, workers alive, partial frames), then Ctrl-C queued and delivered
        # on SIGCONT, so nothing can finish between the check and the signal
        os.killpg(proc.pid, signal.SIGSTOP)
        assert proc.poll() is None and _partial_frames(out) and any(alive(p) for p in workers)
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole group
        os.killpg(proc.pid, signal.SIGCONT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGCONT)
            proc.kill()
    assert proc.returncode == 130
    assert err.strip().splitlines() == ["placematch generate: interrupted"]
    deadline = time.time() + 10
    while any(alive(p) for p in workers) and time.time() < deadline:
        time.sleep(0.05)
    assert not [p for p in workers if alive(p)]
    assert _partial_frames(out)  # kept for the resume


def test_sigterm_cleans_up_and_keeps_the_partial_run(tmp_path):
    out = tmp_path / "ds"
    # a run long enough that it cannot finish between the poll and the signal on a busy machine
    proc = _start(out, workers=1, frames=1000, length=600.0)
    try:
        _wait_for(lambda: len(_partial_frames(out)) >= 3, proc)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 143 and err.strip().splitlines() == ["placematch generate: terminated"]
    assert _partial_frames(out)  # whole frames kept for the resume ...
    assert not list(out.glob(".*.partial/frames/.*"))  # ... and no half-written temporary
    assert not (out / gen.PID_FILE).exists()


@pytest.mark.parametrize("signal_name", ["SIGTERM", "SIGINT"])
def test_a_sigterm_a_library_turned_into_its_error_keeps_the_partial_runs(tmp_path, monkeypatch, signal_name):
    # SIGTERM (or Ctrl-C) inside a GL call whose bare except raises the library's own error:
    # the command ends as terminated / interrupted (cli.main), and the frames already on disk
    # must stay for the resume, as after any such signal, not be dropped as after a failure
    import placematch_io

    request, stop = ((placematch_io.request_termination, placematch_io.Terminated) if signal_name == "SIGTERM"
                     else (placematch_io.request_interrupt, KeyboardInterrupt))

    real = gen.render_block
    calls = {"n": 0}

    def render_then_terminated(task):
        calls["n"] += 1
        if calls["n"] == 1:
            return real(task)  # the first block is rendered whole
        try:
            request()  # what the signal's handler does (placeenv.cli installs both)
        except BaseException:
            pass  # the library's bare except ...
        raise RuntimeError("GLError: invalid operation")  # ... and its own error

    monkeypatch.setattr(gen, "render_block", render_then_terminated)
    conf = get_preset("demo", {"size": [32, 24], "frames": 2 * gen.BLOCK_FRAMES, "runs": RUNS, "route": {"length": LENGTH}})
    try:
        with pytest.raises(stop):
            gen.main(conf, tmp_path / "ds", workers=1, progress=False)
    finally:
        placematch_io.clear_termination()
    kept = _partial_frames(tmp_path / "ds")
    assert len(kept) == gen.BLOCK_FRAMES  # the first block's frames, kept for the resume
    # and a failure that is not a termination still drops them (nothing half-made stays)
    calls["n"] = 0

    def render_then_fail(task):
        calls["n"] += 1
        if calls["n"] == 1:
            return real(task)
        raise RuntimeError("GLError: invalid operation")

    monkeypatch.setattr(gen, "render_block", render_then_fail)
    with pytest.raises(RuntimeError, match="GLError"):
        gen.main(conf, tmp_path / "ds2", workers=1, progress=False)
    assert not _partial_frames(tmp_path / "ds2") and not list(gen.partial_runs(tmp_path / "ds2"))


def _command(monkeypatch, name: str, run, help_text: str = "a test command") -> None:
    """Register ``run`` as the CLI command ``name`` (in a module of its own, as the real ones are)."""
    import types

    from placeenv import cli

    module = types.ModuleType(f"{name}_command")
    module.add_arguments = lambda parser: None
    module.run = run
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setitem(cli.COMMANDS, name, module.__name__)
    monkeypatch.setitem(cli.HELP, name, help_text)


def test_a_command_run_from_a_thread_or_a_command_leaves_the_pending_stop_alone(monkeypatch):
    # the stop requests are process-wide: only the outermost call on the main thread (which
    # owns the signal handlers) clears them, so a nested or threaded call cannot lose a SIGTERM
    import threading

    import placematch_io
    from placeenv import cli

    _command(monkeypatch, "inner", lambda args: 0, "a command run from another")
    seen = {}

    def outer_run(args):
        try:
            placematch_io.request_termination()  # a SIGTERM whose exception a library swallowed
        except BaseException:
            pass
        assert cli.main(["inner"]) == 0  # a command run from this one ...
        seen["after nested"] = placematch_io.termination_requested()
        t = threading.Thread(target=lambda: seen.setdefault("thread", cli.main(["inner"])))
        t.start()
        t.join()  # ... and one from another thread
        seen["after thread"] = placematch_io.termination_requested()
        seen["handler"] = signal.getsignal(signal.SIGTERM)
        placematch_io.check_terminated()
        return 0

    _command(monkeypatch, "outer", outer_run, "a command that runs another")
    before = signal.getsignal(signal.SIGTERM)
    assert cli.main(["outer"]) == 143
    assert seen == {"after nested": True, "thread": 0, "after thread": True, "handler": cli._terminate}
    assert signal.getsignal(signal.SIGTERM) is before and not placematch_io.termination_requested()


def test_an_ignored_sigint_stays_ignored(monkeypatch):
    # in a background job of a non-interactive shell SIGINT is ignored: the command must not
    # start reacting to it
    from placeenv import cli

    seen = []
    _command(monkeypatch, "fake", lambda args: seen.append(signal.getsignal(signal.SIGINT)) or 0)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        assert cli.main(["fake"]) == 0
        assert seen == [signal.SIG_IGN] and signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


@pytest.mark.parametrize("signum, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
@pytest.mark.parametrize("after", ["library error", "checked later"])
def test_a_signal_swallowed_by_a_library_still_ends_the_command_as_that_signal(monkeypatch, capsys, after, signum,
                                                                                 code, word):
    # PyOpenGL has bare excepts: a SIGTERM or Ctrl-C raised inside a GL call could be
    # swallowed (the command then ran to the end, exit 0) or turned into the library's own
    # error (exit 1)
    import placematch_io
    from placeenv import cli

    def run(args):
        # the handler cli.main installs (for SIGINT it replaces Python's, which only raises)
        assert signal.getsignal(signum) is (cli._terminate if signum == signal.SIGTERM else cli._interrupt)
        try:
            signal.getsignal(signum)(signum, None)  # the signal landing in a GL call
        except BaseException:
            pass  # the library's bare except
        if after == "library error":
            raise RuntimeError("GLError: invalid operation")
        placematch_io.check_terminated()  # the next safe point of a long loop
        return 0

    _command(monkeypatch, "fake", run, f"a command that is {word}")
    # Python's own SIGINT handler, whatever this test process was started with (a background
    # job of a non-interactive shell starts with SIGINT ignored)
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert cli.main(["fake"]) == code
        assert capsys.readouterr().err.strip() == f"placematch fake: {word}"
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # Python's own again
        # the request ends with its command: later work in this process is not stopped
        assert not placematch_io.termination_requested() and not placematch_io.interrupt_requested()
        placematch_io.check_terminated()
    finally:
        signal.signal(signal.SIGINT, previous)
