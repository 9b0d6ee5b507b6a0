"""The ``placematch`` command: one dispatcher, one module per subcommand.

Each subcommand module defines ``add_arguments(parser)`` and ``run(args) -> int``; its
docstring's first line is the help text. Modules are imported only when their command
runs, so ``placematch --help`` stays fast and ``align`` never loads the renderer.
Bad arguments exit with code 2 and a message naming the argument: every input error in
this project is a ``ValueError`` (``SequenceError``, ``DatasetError``, ...) raised before
any work, so the dispatcher turns those (and unreadable or unwritable paths, ``OSError``)
into ``placematch CMD: error: ...`` and exit code 2. Ctrl-C ends a command with one line
and exit code 130; SIGTERM with 143, after the same clean-up (temporary files and folders
removed, partial runs kept for a resume). Warnings print as ``placematch CMD: warning: ...``.
"""
from __future__ import annotations

import argparse
import errno
import importlib
import signal
import sys
import threading
import warnings
from typing import Any, Sequence

import placematch_io

#: subcommand -> module implementing it
COMMANDS: dict[str, str] = {
    "align": "aligner.commands.align",
    "compare": "aligner.commands.compare",
    "localise": "aligner.commands.localise",
    "describe": "aligner.commands.describe",
    "suite": "aligner.commands.suite",
    "generate": "scenes.commands.generate",
    "show": "scenes.commands.show",
    "run-agent": "placeenv.commands.run_agent",
    "demo": "placeenv.commands.demo",
}

# One-line help without importing the modules (kept in step with their docstrings).
HELP: dict[str, str] = {
    "align": "align a test sequence to one or more references with the max-flow network",
    "compare": "run the max-flow aligner and the baselines on the same data; table + PR curves",
    "localise": "localise many test runs against a map of reference runs, one task per test run",
    "describe": "describe runs' frames once, into the descriptor cache that align and localise read",
    "suite": "run matchers on the held-out suite: long re-timed, partial and multi-reference cases, tuning and check halves",
    "generate": "render a dataset of runs from a named preset",
    "show": "contact sheet and speed profiles of a generated dataset",
    "run-agent": "run agents in PlaceMatch-v0 and print their scored summaries side by side",
    "demo": "the main job: generate a scenario, align, compare, draw everything",
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="placematch", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        p = sub.add_parser(name, help=HELP[name], description=HELP[name])
        if name == command:
            importlib.import_module(COMMANDS[name]).add_arguments(p)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    if command is not None and command not in COMMANDS:
        build_parser().print_usage(sys.stderr)
        print(f"placematch: error: unknown command {command!r}; choose from {', '.join(COMMANDS)}", file=sys.stderr)
        return 2
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    formatwarning = warnings.formatwarning
    # The signal handlers (and the process-wide stop requests they record) belong to the
    # outermost call on the main thread, where handlers live: a call from another thread,
    # or from inside a command, leaves another command's pending stop alone.
    owner = threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) is not _terminate
    replaced: list[tuple[int, Any]] = []  # (signal, the handler it had), to put back
    try:
        warnings.formatwarning = lambda message, *_a, **_k: f"placematch {args.command}: warning: {message}\n"
        if owner:
            placematch_io.clear_termination()
            replaced.append((signal.SIGTERM, signal.signal(signal.SIGTERM, _terminate)))
            # Ctrl-C remembered as SIGTERM is; only over Python's own handler (an ignored
            # SIGINT, as in a background job of a non-interactive shell, stays ignored)
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                replaced.append((signal.SIGINT, signal.signal(signal.SIGINT, _interrupt)))
        module = importlib.import_module(COMMANDS[args.command])
        try:
            return int(module.run(args) or 0)
        except Exception:
            # SIGTERM or Ctrl-C raised inside a library that turned it into its own error
            # (or swallowed it and failed later): still that stop, with its exit code
            stop = placematch_io.pending_stop()
            if stop is not None:
                raise stop from None
            raise
    except (ValueError, OSError) as e:
        if isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EDQUOT):  # however deep it came from
            e = placematch_io.no_space(e, e.filename or "the output")
        parser.exit(2, f"placematch {args.command}: error: {e}\n")
    except KeyboardInterrupt:
        print(f"placematch {args.command}: interrupted", file=sys.stderr)
        return 130
    except _Terminated:
        print(f"placematch {args.command}: terminated", file=sys.stderr)
        return 143
    finally:
        warnings.formatwarning = formatwarning
        # the handlers first, so that no signal can set a request after it is cleared (None:
        # a handler set outside Python, which signal.signal cannot put back: the default)
        for signum, handler in reversed(replaced):
            signal.signal(signum, signal.SIG_DFL if handler is None else handler)
        if owner:
            placematch_io.clear_termination()  # a request ends with its command (main may run again in-process)
    return 0


_Terminated = placematch_io.Terminated


def _terminate(signum: int, frame: object) -> None:
    placematch_io.request_termination()


def _interrupt(signum: int, frame: object) -> None:
    placematch_io.request_interrupt()


if __name__ == "__main__":
    sys.exit(main())
