"""contact sheet and speed profiles of a generated dataset

``placematch show DIR --out sheet.png [--speed-out speed.png] [--places N]`` draws the
same places across all runs (one column per place, one row per run, the test run last)
and, beside it (``sheet_speed.png`` unless ``--speed-out``), every run's speed v(t) and
position s(t). ``DIR`` may also be any folder of frames, or of run folders of frames:
then the columns are equal fractions of every run and, without poses, there is no
speed plot.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from placematch_io import output_path

from scenes.show import MAX_PLACES, check_places, main


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dataset", type=Path,
                        help="a dataset folder written by `placematch generate`, a folder of frames, or of run folders")
    parser.add_argument("--out", required=True, type=output_path, help="contact sheet PNG")
    parser.add_argument("--speed-out", type=Path, default=None, help="speed plot PNG (default: <out>_speed.png)")
    parser.add_argument("--places", type=int, default=6, help=f"columns: places along the route (default 6, at most {MAX_PLACES})")


def run(args: argparse.Namespace) -> int:
    check_places(args.places)  # before anything is read: 2000 columns took 3.9 GB
    sheet, speed = main(args.dataset, args.out, speed_out=args.speed_out, n_places=args.places)
    print(f"wrote {sheet} and {speed}" if speed is not None else f"wrote {sheet} (no poses: no speed plot)")
    return 0
