"""render a dataset of runs from a named preset

``placematch generate PRESET --out DIR [--seed N] [--frames N] [--size WxH] [--length M]
[--workers N | --scheduler ADDRESS|local] [--set JSON]`` renders every run of the preset into
DIR with a progress bar, using all cores by default (processes, each with its own renderer),
or on a Dask cluster (one task per run and block of frames; DIR must be on storage every
worker sees). Re-running the same
command resumes: finished runs are checked against their recorded config and skipped.
Every bad argument is reported (exit code 2) before anything is rendered.
"""
from __future__ import annotations

import argparse
import json
import re
from typing import Any

from placematch_io import execution, output_path
from scenes.generate import GenerateError, check_out_dir, check_size, main
from scenes.plan import DatasetPlan, resolve
from scenes.presets import PRESETS


def parse_size(text: str) -> list[int]:
    """``"320x240"`` -> ``[320, 240]``, or GenerateError naming the bad text."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", str(text))
    if not m:
        raise GenerateError(f"--size must look like WIDTHxHEIGHT, e.g. 320x240; got {text!r}")
    return check_size([int(m.group(1)), int(m.group(2))])


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("preset", help=f"one of: {', '.join(PRESETS)}")
    parser.add_argument("--out", required=True, type=output_path,
                        help="dataset folder (created; resumed if present; a non-empty folder no generate wrote "
                             "only with --force)")
    parser.add_argument("--force", action="store_true",
                        help="generate into a non-empty folder that no generate wrote (its files are kept)")
    parser.add_argument("--seed", type=int, default=None, help="world/route/jitter/speed seed (default: the preset's)")
    parser.add_argument("--frames", type=int, default=None, help="cap on frames per run (default: the whole route)")
    parser.add_argument("--size", default=None, help="frame size WxH (default: the preset's, e.g. 320x240)")
    parser.add_argument("--length", type=float, default=None, help="route length in metres (default: the preset's)")
    execution.add_arguments(parser, what="rendering")
    parser.add_argument("--set", dest="overrides", default=None, metavar="JSON",
                        help='nested overrides of the preset, e.g. \'{"world": {"repetitiveness": 0.5}}\'')
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args: argparse.Namespace) -> DatasetPlan:
    """The plan the arguments describe: preset + overrides, resolved once (raises before any work)."""
    overrides: dict[str, Any] = {}
    if args.overrides:
        try:
            overrides = json.loads(args.overrides)
        except ValueError as e:
            raise GenerateError(f"--set must be a JSON object: {e}") from e
        if not isinstance(overrides, dict):
            raise GenerateError(f"--set must be a JSON object, got {args.overrides!r}")
    if args.seed is not None:
        if args.seed < 0:
            raise GenerateError(f"--seed must be >= 0, got {args.seed}")
        overrides["seed"] = args.seed
    if args.frames is not None:
        if args.frames < 1:
            raise GenerateError(f"--frames must be a positive number of frames, got {args.frames}")
        overrides["frames"] = args.frames
    if args.size is not None:
        overrides["size"] = parse_size(args.size)
    if args.length is not None:
        if not args.length > 0:
            raise GenerateError(f"--length must be > 0 metres, got {args.length}")
        overrides.setdefault("route", {})["length"] = args.length
    execution.Executor.from_args(args)  # --workers / --scheduler checked before any work
    return resolve(args.preset, overrides)


def run(args: argparse.Namespace) -> int:
    conf = config_from_args(args)
    # the scheduler is reached (or a LocalCluster started) before the output folder is made
    with execution.Executor.from_args(args) as executor:
        check_out_dir(args.out, args.force)
        out = main(conf, args.out, progress=not args.no_progress, executor=executor, force=args.force)
    runs = ", ".join(conf["runs"])
    print(f"dataset {out}: runs {runs}; test {conf['test']}; {conf['size'][0]}x{conf['size'][1]}")
    return 0
