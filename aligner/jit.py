"""When to run numba's compiled kernels and when their numpy twins.

Every compiled kernel in PlaceMatch has a numpy twin that gives the same results bit for
bit (tests hold them to it), so the choice between them is about time only. Compiled
kernels run 5-100x faster, but numba costs ~1 s once per process before the first of them
runs (its import 0.3 s; its typing registries, the scipy it loads and the cached machine
code 0.6 s). On a small job (Gardens Point: 200 frames against two references) the twins
finish all their work in less time than that start-up.

So the choice is a ski rental (rent until the rent paid reaches the price of buying):

- ``auto`` (the default): the twins run while the time they have taken in this process,
  plus the estimate of the call at hand, stays under :data:`START_UP_SECONDS`; after that
  (or at once, for a call estimated bigger than that) numba is loaded and every later
  call is compiled. No job pays more than about twice what the better choice in hindsight
  would have cost, and a small one never loads numba;
- ``always``: compiled whenever numba is installed (what the tests use, so that every
  test of a kernel runs the kernel);
- ``never``: the twins only (also ``PLACEMATCH_NO_JIT=1``, and what a machine without
  numba gets).

``PLACEMATCH_JIT=auto|always|never`` sets the mode for a process (:func:`set_mode` for
the rest of one). Kernels are declared with :func:`kernel` (compiled on the first call
that wants them: a module of kernels imports without numba) or :func:`njit` (compiled
now: code that always runs compiled, such as the online tracker's step).
"""
from __future__ import annotations

import functools
import importlib.util
import os
import sys
import threading
import time
from contextlib import contextmanager
from typing import Any, Callable, Iterator

MODES = ("auto", "always", "never")
#: what numba's start-up costs a process, in CPU seconds (measured 0.8-1.1 s here: import,
#: registries, cached code)
START_UP_SECONDS = 1.0


class JitError(ValueError):
    """A bad ``PLACEMATCH_JIT`` value or mode; the message names it."""


def _env_mode() -> str:
    if os.environ.get("PLACEMATCH_NO_JIT"):
        return "never"
    value = os.environ.get("PLACEMATCH_JIT", "auto").strip().lower() or "auto"
    if value not in MODES:
        raise JitError(f"PLACEMATCH_JIT must be one of {', '.join(MODES)}, got {os.environ['PLACEMATCH_JIT']!r}")
    return value


class _State:
    mode: str = _env_mode()
    #: CPU seconds the twins have run in this process (the rent paid)
    rented: float = 0.0
    #: numba loaded and a kernel module compiled: start-up paid, compile from now on
    started: bool = False
    #: kernels declared with :func:`kernel`, per module, in definition order (callees first)
    lazy: dict[str, list[tuple[str, dict[str, Any]]]] = {}


#: per thread: every call compiled (see :func:`compiling`)
_forced = threading.local()


def mode() -> str:
    return _State.mode


def set_mode(value: str) -> str:
    """Set the mode for the rest of this process; returns the previous one."""
    if value not in MODES:
        raise JitError(f"jit mode must be one of {', '.join(MODES)}, got {value!r}")
    previous, _State.mode = _State.mode, value
    return previous


@contextmanager
def using(value: str) -> Iterator[None]:
    """The mode ``value`` inside the ``with`` block."""
    previous = set_mode(value)
    try:
        yield
    finally:
        set_mode(previous)


@functools.cache
def installed() -> bool:
    """numba can be imported (looked up once, not imported: the lookup alone is ~0.1 ms,
    and every kernel call asks)."""
    return importlib.util.find_spec("numba") is not None


def available() -> bool:
    """Compiled kernels are possible: numba is installed and the mode is not ``never``."""
    return _State.mode != "never" and installed()


def wanted(estimate: float) -> bool:
    """Run the call at hand compiled? ``estimate``: the CPU seconds its twin would take."""
    if not available():
        return False
    if _State.mode == "always" or _State.started or getattr(_forced, "on", False):
        return True
    return _State.rented + float(estimate) >= START_UP_SECONDS


@contextmanager
def compiling() -> Iterator[None]:
    """Every call in the ``with`` block, on this thread, compiled (unless compiled kernels are
    not available): how a command loads the kernels it will need on a thread, ahead of them."""
    previous = getattr(_forced, "on", False)
    _forced.on = True
    try:
        yield
    finally:
        _forced.on = previous


def rent(seconds: float) -> None:
    """Record ``seconds`` spent in a twin."""
    _State.rented += float(seconds)


@contextmanager
def renting() -> Iterator[None]:
    """Count the ``with`` block as twin work (:func:`rent`): the CPU time of this thread,
    not the wall, so that references matched on threads are not counted once per thread
    waiting, nor a loaded machine's waits as work (numba's start-up is CPU work too)."""
    t = time.thread_time()
    try:
        yield
    finally:
        rent(time.thread_time() - t)


def kernel(*args: Any, **options: Any) -> Callable:
    """Declare a compiled kernel: ``@kernel(cache=True, nogil=True)``, options as numba's
    ``njit``. The function stays plain Python (and importable without numba) until
    :func:`compile_module` replaces it, in its module's globals, by numba's dispatcher,
    which is how the other kernels of the module call it."""
    def register(f: Callable) -> Callable:
        _State.lazy.setdefault(f.__module__, []).append((f.__name__, options))
        return f

    return register(args[0]) if args and callable(args[0]) else register


def compile_module(name: str) -> bool:
    """Replace the :func:`kernel` functions of module ``name`` by numba dispatchers (each
    compiles, or loads its cached machine code, on its first call). False without numba."""
    if not available():
        return False
    module = sys.modules[name]
    declared = _State.lazy.get(name, [])
    if declared and not hasattr(getattr(module, declared[-1][0]), "py_func"):
        from numba import njit as numba_njit

        g = module.__dict__
        for fname, options in declared:  # callees are declared (and so compiled) first
            if not hasattr(g[fname], "py_func"):
                g[fname] = numba_njit(**options)(g[fname])
    _State.started = True
    return True


def njit(*args: Any, **options: Any) -> Callable:
    """numba's ``njit`` now, for code that always runs compiled when it can; the function
    unchanged (plain Python, same results) when compiled kernels are not available."""
    if available():
        from numba import njit as numba_njit

        _State.started = True
        return numba_njit(*args, **options)

    def wrap(f: Callable) -> Callable:
        return f

    return wrap(args[0]) if args and callable(args[0]) else wrap
