"""The ``--conf NAME --out DIR --workers N`` front end every experiment script shares."""
from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from .errors import ExperimentError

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
    """The ``--conf NAME --out DIR --workers N`` front end every experiment script shares.

    Bad arguments exit 2 with a message naming them, before any work.
    """
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--conf", default=default_conf, help=f"named configuration: {', '.join(confs)} (default {default_conf})")
    p.add_argument("--out", type=Path, default=default_out, help=f"output folder (default {default_out})")
    p.add_argument("--workers", type=int, default=default_workers,
                   help="processes for independent settings (default: all cores)" if default_workers is None
                   else f"processes (default {default_workers})")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    if args.conf not in confs:
        p.error(f"--conf {args.conf!r}: unknown configuration; choose from {', '.join(confs)}")
    if args.workers is not None and args.workers < 1:
        p.error(f"--workers {args.workers}: must be >= 1")
    t0 = time.perf_counter()
    try:
        main(copy.deepcopy(dict(confs[args.conf])), args.out, workers=args.workers, progress=not args.quiet)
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
