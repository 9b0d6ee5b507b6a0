"""The ``--conf NAME --out DIR --workers N | --scheduler ADDRESS`` front end every experiment script shares."""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from placematch_io import execution

from .errors import ExperimentError
from .parallel import CACHE_DIR


def experiment_cli(
    confs: Mapping[str, Mapping[str, Any]],
    main: Callable[..., list[dict[str, Any]]],
    *,
    description: str,
    default_conf: str,
    default_out: Path,
    default_workers: int | None = None,
    argv: Sequence[str] | None = None,
) -> int:
    """The ``--conf NAME --out DIR --workers N | --scheduler ADDRESS`` front end every experiment script shares.

    The tasks run on one :class:`~placematch_io.execution.Executor`; each result is cached in
    ``--cache-dir`` (default ``OUT/.task-cache``), so the same command after an interruption
    runs only the missing tasks. Bad arguments exit 2 with a message naming them, before any work.
    """
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--conf", default=default_conf, help=f"named configuration: {', '.join(confs)} (default {default_conf})")
    p.add_argument("--out", type=Path, default=default_out, help=f"output folder (default {default_out})")
    execution.add_arguments(p, default_workers=default_workers, what="independent settings")
    p.add_argument("--cache-dir", type=Path, default=None,
                   help=f"per-task result cache, for resuming an interrupted sweep (default OUT/{CACHE_DIR})")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    # --workers' default applies to the local pool only: beside --scheduler ADDRESS it would clash
    p.set_defaults(workers=None)
    args = p.parse_args(argv)
    if args.conf not in confs:
        p.error(f"--conf {args.conf!r}: unknown configuration; choose from {', '.join(confs)}")
    if args.workers is None and args.scheduler is None:
        args.workers = default_workers
    try:
        executor = execution.Executor.from_args(args)
    except execution.ExecutionError as e:
        p.error(str(e))
    t0 = time.perf_counter()
    try:
        with executor:
            main(copy.deepcopy(dict(confs[args.conf])), args.out, workers=args.workers, progress=not args.quiet,
                 executor=executor, cache_dir=args.cache_dir)
    except (ExperimentError, OSError, ValueError) as e:
        print(f"{Path(sys.argv[0]).name}: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out} in {time.perf_counter() - t0:.1f} s")
    return 0


def script_main(module: Any, default_out: Path, argv: Sequence[str] | None = None) -> int:
    """A ``scripts/`` front end's whole body: :func:`experiment_cli` on an experiment module.

    The module's docstring is the help text, its ``confs`` the choices (``report`` the
    default) and its ``DEFAULT_WORKERS`` (if any) the default ``--workers``.
    """
    return experiment_cli(module.confs, module.main, description=module.__doc__, default_conf="report",
                          default_out=default_out, default_workers=getattr(module, "DEFAULT_WORKERS", None),
                          argv=argv)
