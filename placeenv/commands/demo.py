"""The main job: generate a scenario, align it, compare with the baselines, draw everything."""
from __future__ import annotations

import argparse
from pathlib import Path

from placematch_io import output_path

from ..demo import check_conf, confs, main


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = confs["default"]
    parser.add_argument("--out", type=output_path, default=Path("placematch-demo"), help="output folder (default ./placematch-demo)")
    parser.add_argument("--scenario", default=d["scenario"], help=f"scenes preset (default {d['scenario']})")
    parser.add_argument("--seed", type=int, default=d["seed"], help="scenario seed")
    parser.add_argument("--k-max", type=int, default=d["k_max"],
                        help="every method's window +-k_max around the diagonal (default: the whole reference)")
    parser.add_argument("--eta", default=d["eta"], help=f"max-flow's smoothness weight: auto or a number (default {d['eta']})")
    parser.add_argument("--formulation", choices=("velocity", "paper", "exact"), default=d["formulation"])
    parser.add_argument("--tolerance-m", type=float, default=d["tolerance_m"], help="true-match tolerance in metres")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def run(args: argparse.Namespace) -> int:
    conf = check_conf({
        "scenario": args.scenario, "seed": args.seed, "k_max": args.k_max, "eta": args.eta if args.eta == "auto" else _number(args.eta),
        "formulation": args.formulation, "tolerance_m": args.tolerance_m,
    })
    from scenes.presets import PRESETS

    if conf["scenario"] not in PRESETS:
        raise ValueError(f"--scenario {conf['scenario']!r} is unknown; known: {', '.join(sorted(PRESETS))}")
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} exists and is not a folder")
    main(conf, args.out, progress=not args.quiet)
    return 0


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"demo: --eta must be 'auto' or a number, got {text!r}") from None
