"""The main job: generate a scenario, align it, compare with the baselines, draw everything."""
from __future__ import annotations

import argparse
from pathlib import Path

import placematch_io
from placematch_io import add_force_argument, output_path

from ..demo import check_conf, confs, main


#: every file the demo writes into --out (its manifest lists them)
OUTPUTS = ("table.md", "table.json", "pr.png", "surface.png", "match_sheet.png", "route_map.png", "matches.csv",
           "experience.graphml", "demo.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    d = confs["default"]
    parser.add_argument("--out", type=output_path, default=Path("placematch-demo"), help="output folder (default ./placematch-demo)")
    parser.add_argument("--scenario", default=d["scenario"], help=f"scenes preset (default {d['scenario']})")
    parser.add_argument("--seed", type=int, default=d["seed"], help="scenario seed")
    parser.add_argument("--k-max", type=int, default=d["k_max"],
                        help="every method's window +-k_max around the diagonal (default: the whole reference)")
    parser.add_argument("--eta", default=d["eta"],
                        help="max-flow's smoothness weight, for --formulation velocity (auto or a number; default "
                             "auto) or paper/exact (a number; default 0.01); the default formulation has none")
    parser.add_argument("--formulation", choices=("global", "velocity", "paper", "exact"), default=d["formulation"],
                        help=f"max-flow's formulation (default {d['formulation']}, align's default)")
    parser.add_argument("--tolerance-m", type=float, default=d["tolerance_m"], help="true-match tolerance in metres")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    add_force_argument(parser)


def _eta(text: str | None, formulation: str) -> float | str | None:
    if formulation == "global":
        if text is not None:
            raise ValueError("--eta does not apply to the default formulation (global: nothing to tune); "
                             "give --formulation velocity, paper or exact")
        return None
    if text is None:
        return "auto" if formulation == "velocity" else 0.01
    return text if text == "auto" else _number(text)


def run(args: argparse.Namespace) -> int:
    conf = check_conf({
        "scenario": args.scenario, "seed": args.seed, "k_max": args.k_max,
        "eta": _eta(args.eta, args.formulation),
        "formulation": args.formulation, "tolerance_m": args.tolerance_m,
    })
    from scenes.presets import PRESETS

    if conf["scenario"] not in PRESETS:
        raise ValueError(f"--scenario {conf['scenario']!r} is unknown; known: {', '.join(sorted(PRESETS))}")
    if args.out.exists() and not args.out.is_dir():
        raise ValueError(f"--out {args.out} exists and is not a folder")
    # the output rules of align/compare (placematch_io.check_output_folder), before any work:
    # only a folder a demo wrote, or --force; never a file of an output's name it cannot prove its own
    placematch_io.check_output_folder(args.out, "--out", OUTPUTS, args.force)
    main(conf, args.out, progress=not args.quiet)
    out = Path(args.out)
    written = {n: placematch_io.file_record(out / n) for n in OUTPUTS if (out / n).is_file()}
    placematch_io.write_manifest(out, written)
    return 0


def _number(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"demo: --eta must be 'auto' or a number, got {text!r}") from None
