"""The one execution layer for work that fans out: a local process pool or a Dask cluster.

Every command and script that runs independent tasks (``generate``'s blocks of frames, the
experiments' settings, ``localise``'s test runs) takes the same two flags and gets one
:class:`Executor` from them:

- ``--workers N`` (default: all cores): N local processes, today's behaviour; Dask is not
  imported. ``N = 1`` runs the tasks in this process.
- ``--scheduler ADDRESS`` (``tcp://host:8786``, ``host:8786``): an existing Dask cluster
  (``dask scheduler`` + ``dask worker``); the cluster has its own workers, so
  ``--workers`` is refused beside it.
- ``--scheduler local``: a Dask ``LocalCluster`` of ``--workers`` processes (default: all
  cores) on this machine, one thread each, started and stopped with the command.

The executor yields results as tasks finish (a tqdm bar moves per finished task), returns
them in task order where asked (:meth:`Executor.map`), retries a task whose worker died or
which raised (Dask ``retries``), and cancels the cluster's futures on Ctrl-C or on the first
error. Data every task reads (``shared``) reaches each worker once: the pool's initializer
or a broadcast ``scatter``; a task reads it with :func:`shared`.

:class:`TaskCache` keeps one result per task on disk (a stable hash of the function, the
task, a context such as the experiment's configuration and the source of the code that
computes it), so an interrupted sweep resumes running only the tasks that are missing.

This is a leaf of the package graph (``placematch_io``: standard library only at import
time), so ``scenes``, ``aligner`` and ``placeenv`` all use it without importing each other;
``dask``/``distributed`` are imported only when a scheduler is asked for.
"""
from __future__ import annotations

import argparse
import ctypes
import hashlib
import importlib.util
import json
import os
import pickle
import re
import signal
import stat
import sys
import uuid
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

from . import write_bytes_atomic

__all__ = [
    "ExecutionError", "Executor", "TaskCache", "add_arguments", "check_scheduler", "check_workers", "die_with_parent",
    "shared", "source_fingerprint", "LOCAL", "WORKER_ENV",
]

#: ``--scheduler local``: a LocalCluster on this machine
LOCAL = "local"
#: environment of every Dask worker process we start: headless EGL rendering, and one
#: llvmpipe thread per worker (N single-threaded workers on N cores; more would contend)
WORKER_ENV = {"PYOPENGL_PLATFORM": "egl", "SDL_VIDEODRIVER": "dummy", "LP_NUM_THREADS": "1"}
#: BLAS/OpenMP thread caps the Dask nanny sets by default (to 1). The aligner's float32 cost
#: products round differently with another OpenBLAS thread count (~1e-7 relative), so a
#: LocalCluster's workers keep this process's settings, as the local pool's processes do:
#: then the cluster's output is byte-identical to the local pool's
BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
#: Dask retries of a task that raised or whose worker was lost
DEFAULT_RETRIES = 3
#: seconds to wait for a scheduler to answer before refusing its address (environment
#: PLACEMATCH_SCHEDULER_TIMEOUT overrides it, e.g. for a scheduler that is slow to start)
CONNECT_TIMEOUT = 10.0

#: seconds the first bytes of a scheduler's handshake may take (a scheduler sends them at
#: once; at most the connect timeout): with Dask's own connect, a refusal within 10 s
HANDSHAKE_TIMEOUT = 3.0
#: seconds a cluster without workers is waited for before it is refused (a worker may be
#: starting); environment PLACEMATCH_WORKER_WAIT overrides it
WORKER_WAIT = 30.0
WORKER_WAIT_ENV = "PLACEMATCH_WORKER_WAIT"

PR_SET_PDEATHSIG = 1  # linux/prctl.h
_ADDRESS = re.compile(r"^(?:(tcp|tls|inproc|ucx|ws|wss)://)?(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+)(?::(\d+))?/?$")


class ExecutionError(ValueError):
    """A bad ``--workers`` / ``--scheduler``, or a scheduler that cannot be reached."""


# --------------------------------------------------------------------------- checking

def check_workers(workers: Any, flag: str = "--workers") -> int | None:
    """``None`` (all cores) or a positive integer; else :class:`ExecutionError` naming ``flag``."""
    if workers is None:
        return None
    if isinstance(workers, bool) or not hasattr(workers, "__index__") or int(workers) < 1:
        raise ExecutionError(f"{flag} must be >= 1 (a number of processes), got {workers!r}")
    return int(workers)


def check_scheduler(address: Any, flag: str = "--scheduler") -> str | None:
    """``None``, ``"local"`` or a scheduler address ``[tcp://]host[:port]``, checked for form
    only (reaching it is :meth:`Executor.__enter__`'s, still before any task runs)."""
    if address is None:
        return None
    if not isinstance(address, str) or not address.strip():
        raise ExecutionError(f"{flag} must be 'local' or a Dask scheduler address like tcp://host:8786, got {address!r}")
    address = address.strip()
    if address == LOCAL:
        return address
    m = _ADDRESS.match(address)
    if not m or (m.group(1) != "inproc" and m.group(3) is None):
        raise ExecutionError(f"{flag} {address!r} is not a scheduler address: expected 'local' or "
                             "[tcp://]HOST:PORT (e.g. tcp://127.0.0.1:8786)")
    if m.group(3) is not None and not 0 < int(m.group(3)) < 65536:
        raise ExecutionError(f"{flag} {address!r}: port {m.group(3)} is not in 1..65535")
    return address if m.group(1) else f"tcp://{address}"


def _probe_scheduler(address: str, timeout: float) -> None:
    """Refuse a TCP address that is not a Dask scheduler, within ``timeout`` seconds.

    A Dask scheduler sends its handshake as soon as a connection is accepted; Dask's own
    connect then waits for that reply with no deadline, so an HTTP server (the dashboard's
    port, a web proxy) held the command forever. Here the first bytes must arrive within
    ``timeout`` and must not be a reply of another protocol. Other transports (tls, ucx,
    inproc) are left to Dask.
    """
    import socket
    import time

    m = _ADDRESS.match(address)
    if not m or m.group(1) not in (None, "tcp") or m.group(3) is None:
        return
    host, port = m.group(2).strip("[]"), int(m.group(3))
    timeout = min(timeout, HANDSHAKE_TIMEOUT)
    deadline = time.monotonic() + timeout
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            sock.settimeout(max(0.05, deadline - time.monotonic()))
            first = sock.recv(16)
    except socket.timeout:
        raise ExecutionError(f"--scheduler {address}: something accepts connections there but sent no Dask "
                             f"handshake within {timeout:g} s: it is not a Dask scheduler (is it a web server, "
                             "e.g. the dashboard's port?)") from None
    except OSError as e:
        raise ExecutionError(f"--scheduler {address}: no Dask scheduler answered there within {timeout:g} s "
                             f"({e.strerror or e}); start one with `dask scheduler` or use --scheduler local") from None
    if not first or first[:4] in (b"HTTP", b"SSH-") or first[:1] == b"<":
        what = "closed the connection" if not first else f"answered {first[:12]!r}"
        raise ExecutionError(f"--scheduler {address}: the server there {what}, which is not a Dask scheduler's "
                             "handshake; give the scheduler's address (tcp://HOST:8786 by default)")


def add_arguments(parser: argparse.ArgumentParser, *, default_workers: int | None = None,
                  what: str = "independent tasks") -> None:
    """``--workers N`` and ``--scheduler ADDRESS|local``, the same for every command."""
    parser.add_argument("--workers", type=int, default=default_workers,
                        help=f"local processes for {what} (default: "
                             f"{'all cores' if default_workers is None else default_workers}); "
                             "with --scheduler local, the LocalCluster's workers")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS|local",
                        help="run the tasks on a Dask cluster: a scheduler address (tcp://host:8786) or 'local' "
                             "for a LocalCluster on this machine (default: the local process pool)")


# --------------------------------------------------------------------------- worker side

_SHARED: dict[str, Any] = {}
_SHARED_FROM: list[Any] = [None]  # the object _SHARED was last filled from (one fill per worker)


def shared() -> dict[str, Any]:
    """The ``shared`` data given to :meth:`Executor.map` (in a worker, or here when run inline)."""
    return _SHARED


def _set_shared(data: dict[str, Any] | None) -> None:
    if _SHARED_FROM[0] is data and data is not None:
        return
    _SHARED.clear()
    _SHARED.update(data or {})
    _SHARED_FROM[0] = data


def die_with_parent(parent: int) -> None:
    """Have the kernel SIGKILL this process when ``parent`` dies (Linux prctl), so a killed
    command leaves no orphan workers; exits at once if the parent is already gone."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before prctl took effect
        os._exit(1)


def _init_pool_worker(data: dict[str, Any] | None, parent: int) -> None:
    # Ctrl-C reaches the whole process group: the parent handles it and stops the pool
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)
    _set_shared(data)


def _dask_call(task: Any, fn: Callable[[Any], Any], data: Any = None) -> Any:
    """One task on a Dask worker: the shared data set once per worker, then ``fn(task)``."""
    for k, v in WORKER_ENV.items():  # workers started by `dask worker` by hand, too
        os.environ.setdefault(k, v)
    if data is not None:
        _set_shared(data)
    return fn(task)


# --------------------------------------------------------------------------- the cache

def source_fingerprint(*modules: str) -> str:
    """A hash of the source files of ``modules`` (packages: every ``.py`` below them), so
    a cached result is never served to changed code."""
    h = hashlib.sha256()
    for name in modules:
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            raise ExecutionError(f"no module {name!r} to fingerprint")
        origin = Path(spec.origin)
        files = sorted(origin.parent.rglob("*.py")) if origin.name == "__init__.py" else [origin]
        for f in files:
            h.update(f.relative_to(origin.parent).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


def _canonical(x: Any) -> Any:
    """JSON-able form of a task (tuples as lists, numpy scalars and arrays as numbers/lists)."""
    if isinstance(x, dict):
        return {str(k): _canonical(v) for k, v in sorted(x.items(), key=lambda kv: str(kv[0]))}
    if isinstance(x, (list, tuple)):
        return [_canonical(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):  # numpy arrays and scalars
        return _canonical(x.tolist())
    if isinstance(x, float) and x != x:
        return "nan"
    if x is None or isinstance(x, (str, int, float, bool)):
        return x
    raise ExecutionError(f"task value of type {type(x).__name__} has no stable hash (use plain data in tasks)")


class TaskCache:
    """One pickled result per task in ``folder``, keyed by a stable hash of the function, the
    task, ``context`` (what else determines the result, e.g. the configuration the shared
    data came from) and ``code`` (e.g. :func:`source_fingerprint`).

    Written atomically (temporary file + rename) by the client as each task reports, so a
    sweep stopped at any point leaves only whole results, and a rerun computes the rest.
    """

    def __init__(self, folder: str | Path, context: Any = None, code: str = "") -> None:
        self.folder = Path(folder)
        self.context = _canonical(context)
        self.code = code

    def key(self, fn: Callable[[Any], Any], task: Any) -> str:
        record = {"fn": f"{fn.__module__}:{fn.__qualname__}", "task": _canonical(task), "context": self.context,
                  "code": self.code}
        return hashlib.sha256(json.dumps(record, sort_keys=True, separators=(",", ":")).encode()).hexdigest()

    def path(self, key: str) -> Path:
        return self.folder / key[:2] / f"{key}.pkl"

    def _trusted(self, p: Path) -> bool:
        """Unpickling runs what the file names: only an entry that is the user's own regular
        file, in folders (the entry's and the cache's) that only the user may write, is read.
        Anything else is a miss, computed again and replaced."""
        uid = os.geteuid()
        try:
            st = os.lstat(p)
            if not stat.S_ISREG(st.st_mode) or st.st_uid != uid:
                return False
            for folder in (p.parent, self.folder):
                fs = os.stat(folder)
                if fs.st_uid != uid or fs.st_mode & 0o022:
                    return False
        except OSError:
            return False
        return True

    def get(self, key: str) -> tuple[bool, Any]:
        p = self.path(key)
        if not p.exists():
            return False, None
        if not self._trusted(p):
            return False, None
        try:
            return True, pickle.loads(p.read_bytes())
        except FileNotFoundError:
            return False, None
        except (pickle.UnpicklingError, EOFError, AttributeError, ImportError):
            return False, None  # unreadable (e.g. written by other code): computed again

    def put(self, key: str, result: Any) -> None:
        p = self.path(key)
        for folder in (self.folder, p.parent):  # private (0700), whatever the umask: see _trusted
            if not folder.is_dir():
                folder.mkdir(parents=True, exist_ok=True)
                os.chmod(folder, 0o700)
        write_bytes_atomic(p, pickle.dumps(result, protocol=pickle.HIGHEST_PROTOCOL))


# --------------------------------------------------------------------------- the executor

class Executor:
    """Run independent tasks on a local process pool (``workers``) or a Dask cluster (``scheduler``).

    Use it as a context manager (the pool or the cluster's client lives for the block)::

        with Executor(workers=args.workers, scheduler=args.scheduler) as ex:
            rows = ex.map(run_task, tasks, shared={"setups": setups}, desc="k_max")

    The arguments are checked here, before any work; the scheduler is reached (or the
    LocalCluster started) on entering, and an unreachable address is an
    :class:`ExecutionError` naming it.
    """

    def __init__(self, workers: int | None = None, scheduler: str | None = None, *,
                 retries: int = DEFAULT_RETRIES, connect_timeout: float | None = None) -> None:
        self.workers = check_workers(workers)
        self.scheduler = check_scheduler(scheduler)
        if self.scheduler not in (None, LOCAL) and self.workers is not None:
            raise ExecutionError(f"--workers and --scheduler {self.scheduler} both given: an existing cluster has "
                                 "its own workers (start more with `dask worker`); use --workers alone for the "
                                 "local pool, or with --scheduler local for a LocalCluster")
        self.retries = int(retries)
        if connect_timeout is None:
            text = os.environ.get("PLACEMATCH_SCHEDULER_TIMEOUT", "")
            try:
                connect_timeout = float(text) if text else CONNECT_TIMEOUT
            except ValueError:
                raise ExecutionError(f"PLACEMATCH_SCHEDULER_TIMEOUT must be a number of seconds, got {text!r}") from None
        self.connect_timeout = float(connect_timeout)
        self.client: Any = None
        self._cluster: Any = None
        self._depth = 0
        #: counts of the last :meth:`map`: tasks run, results taken from the cache
        self.last_counts = {"ran": 0, "cached": 0}

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "Executor":
        return cls(workers=getattr(args, "workers", None), scheduler=getattr(args, "scheduler", None))

    @property
    def is_cluster(self) -> bool:
        return self.scheduler is not None

    def describe(self) -> str:
        if not self.is_cluster:
            return f"local pool of {self.local_workers()} process(es)"
        return f"Dask cluster at {self.client.scheduler.address if self.client else self.scheduler}"

    def local_workers(self, tasks: int | None = None) -> int:
        """Processes of the local pool: ``workers`` or all cores, at most one per task."""
        n = self.workers or max(1, os.cpu_count() or 1)
        return max(1, min(n, tasks)) if tasks is not None else n

    # ---------------------------------------------------------------- lifetime

    def __enter__(self) -> "Executor":
        if self._depth == 0 and self.is_cluster:
            self._connect()
        self._depth += 1
        return self

    def __exit__(self, *exc: Any) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.close()

    def _connect(self) -> None:
        if self.scheduler != LOCAL:
            _probe_scheduler(self.scheduler, self.connect_timeout)  # before Dask's ~1 s import
        import logging

        import dask
        from distributed import Client, LocalCluster

        if self.scheduler == LOCAL:
            # processes (not threads): GIL-bound numpy/python work and one EGL context per
            # worker; the nanny restarts a worker that dies, and the env reaches its process.
            # The nanny also writes its pre-spawn variables into this process's environment:
            # only the thread settings this process already has (see BLAS_THREAD_VARS)
            keep = {k: os.environ[k] for k in BLAS_THREAD_VARS if k in os.environ}
            with dask.config.set({"distributed.nanny.pre-spawn-environ": keep}):
                self._cluster = LocalCluster(n_workers=self.local_workers(), threads_per_worker=1, processes=True,
                                             dashboard_address=None, silence_logs=logging.ERROR,
                                             env=dict(WORKER_ENV))
            self.client = Client(self._cluster)
            return
        try:
            self.client = Client(self.scheduler, timeout=self.connect_timeout)
        except (OSError, TimeoutError) as e:
            raise ExecutionError(f"--scheduler {self.scheduler}: no Dask scheduler answered there within "
                                 f"{self.connect_timeout:g} s ({type(e).__name__}: {e}); start one with "
                                 "`dask scheduler` or use --scheduler local") from None
        self._wait_for_workers()

    def _wait_for_workers(self) -> None:
        """A cluster without workers would hold every task forever: say so, wait
        :data:`WORKER_WAIT` seconds (``$PLACEMATCH_WORKER_WAIT``) for one, then refuse."""
        if self.cluster_workers() > 0:
            return
        text = os.environ.get(WORKER_WAIT_ENV, "")
        try:
            wait = float(text) if text else WORKER_WAIT
        except ValueError:
            raise ExecutionError(f"{WORKER_WAIT_ENV} must be a number of seconds, got {text!r}") from None
        print(f"placematch: the Dask cluster at {self.scheduler} has no workers yet; waiting up to {wait:g} s "
              f"for one (start them with `dask worker {self.scheduler}`)", file=sys.stderr, flush=True)
        try:
            self.client.wait_for_workers(1, timeout=wait)
        except (TimeoutError, OSError):
            self.close()
            raise ExecutionError(f"--scheduler {self.scheduler}: the cluster has no workers after {wait:g} s; "
                                 f"start some with `dask worker {self.scheduler}` (or set {WORKER_WAIT_ENV} "
                                 "to wait longer)") from None

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def cluster_workers(self) -> int:
        """Workers the cluster has now (0 before entering)."""
        return len(self.client.scheduler_info(n_workers=-1)["workers"]) if self.client is not None else 0

    # ---------------------------------------------------------------- running

    def as_completed(self, fn: Callable[[Any], Any], tasks: Sequence[Any], *, shared: dict[str, Any] | None = None,
                     desc: str = "tasks", unit: str = "task", progress: bool = True,
                     cache: TaskCache | None = None) -> Iterator[tuple[int, Any]]:
        """Yield ``(index, fn(tasks[index]))`` as tasks finish (cached results first).

        ``fn`` must be a module-level function (it is pickled by reference). With a
        ``cache``, each result is written there as it arrives and cached tasks are not run.
        The first error (after Dask's retries) stops the rest and is raised here; so is
        Ctrl-C, after cancelling the cluster's futures or killing the pool's processes.
        """
        from tqdm import tqdm

        tasks = list(tasks)
        keys = [cache.key(fn, t) for t in tasks] if cache is not None else None
        todo = []
        cached: list[tuple[int, Any]] = []
        for i in range(len(tasks)):
            hit, value = cache.get(keys[i]) if keys is not None else (False, None)
            if hit:
                cached.append((i, value))
            else:
                todo.append(i)
        self.last_counts = {"ran": 0, "cached": len(cached)}
        with tqdm(total=len(tasks), initial=len(cached), desc=desc, unit=unit, disable=not progress, leave=False,
                  file=sys.stderr) as bar:
            yield from cached
            if not todo:
                return
            if not self.is_cluster:
                runner = self._local(fn, [tasks[i] for i in todo], shared)
            else:
                if self.client is None:
                    raise RuntimeError("Executor used outside its with-block")
                runner = self._dask(fn, [tasks[i] for i in todo], shared, desc)
            for j, value in runner:
                i = todo[j]
                if keys is not None:
                    cache.put(keys[i], value)
                self.last_counts["ran"] += 1
                bar.update(1)
                yield i, value

    def map(self, fn: Callable[[Any], Any], tasks: Sequence[Any], **kwargs: Any) -> list[Any]:
        """``[fn(t) for t in tasks]`` in task order (see :meth:`as_completed` for the arguments)."""
        tasks = list(tasks)
        out: list[Any] = [None] * len(tasks)
        for i, value in self.as_completed(fn, tasks, **kwargs):
            out[i] = value
        return out

    def _local(self, fn: Callable[[Any], Any], tasks: list[Any], data: dict[str, Any] | None) -> Iterator[tuple[int, Any]]:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        n = self.local_workers(len(tasks))
        if n == 1:
            _set_shared(data)
            for i, t in enumerate(tasks):
                yield i, fn(t)
            return
        pool = ProcessPoolExecutor(n, initializer=_init_pool_worker, initargs=(data, os.getpid()))
        try:
            futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for f in sorted(done, key=futures.get):
                    yield futures[f], f.result()
            pool.shutdown(wait=True)
        except BaseException:
            kill_pool(pool)
            raise

    def _dask(self, fn: Callable[[Any], Any], tasks: list[Any], data: dict[str, Any] | None,
              desc: str) -> Iterator[tuple[int, Any]]:
        from distributed import as_completed

        client = self.client
        extra = {}
        if data is not None:
            # once per worker (and to workers that join later, from a peer that has it)
            extra["data"] = client.scatter([data], broadcast=True, hash=False)[0]  # one future, not one per key
        token = uuid.uuid4().hex[:8]
        keys = [f"{re.sub(r'[^A-Za-z0-9_-]', '_', desc)}-{token}-{i}" for i in range(len(tasks))]
        futures = client.map(_dask_call, tasks, key=keys, retries=self.retries, pure=False, fn=fn, **extra)
        index = {f.key: i for i, f in enumerate(futures)}
        try:
            for f in as_completed(futures):
                value = f.result()
                yield index[f.key], value
                f.release()
        except BaseException:
            client.cancel(futures, force=True)  # Ctrl-C or an error: the cluster stops these tasks
            raise
        finally:
            if "data" in extra:
                extra["data"].release()


def kill_pool(pool: Any) -> None:
    """Stop a ProcessPoolExecutor at once: kill its processes (waiting for running tasks
    would keep Ctrl-C waiting for minutes), wait until they are gone, drop queued tasks."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for p in procs:
        p.kill()
    for p in procs:
        p.join(5)
    pool.shutdown(wait=False, cancel_futures=True)
