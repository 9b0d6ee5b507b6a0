"""run the max-flow aligner and the baselines on the same data; table + PR curves

    placematch compare --test DIR --ref DIR [--ref DIR ...] --out DIR [--k-max 5] [--tolerance 3]
    placematch compare --dataset DIR --out DIR [--tolerance-m 5]

With ``--test/--ref`` the sequences are taken as synchronised (frame j is frame j, as in
Gardens Point) and a match is correct within ``--tolerance`` frames. With ``--dataset`` (a
folder written by ``placematch generate``) the ground truth is metric: the arc length ``s``
of every frame from its run's ``poses.csv``, correct within ``--tolerance-m`` metres.
Writes ``table.md``, ``table.json`` and ``pr.png`` to ``--out``.
"""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

from .. import resources
from ..atomic import OutputSet, check_output_folder
from ..compare import METHODS, CompareError, confs, count_frames, default_size, main, select_methods
from ..metrics import GroundTruth
from ..sequences import check_images, parse_size, warn_same_folders

OUTPUTS = ("table.md", "table.json", "pr.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("data (either --test and --ref, or --dataset)")
    src.add_argument("--test", type=Path, help="folder of test frames")
    src.add_argument("--ref", type=Path, action="append", default=[], help="folder of reference frames (repeat)")
    src.add_argument("--dataset", type=Path, help="a generated dataset folder (dataset.json, runs, poses.csv)")
    parser.add_argument("--out", type=Path, required=True, help="output folder for table.md/json and pr.png")
    parser.add_argument("--conf", choices=sorted(confs), default="same-window",
                        help="search ranges: same-window (all ±k_max), paper (SeqSLAM/ABLE-M whole reference), "
                             "wide (k_max=100, baselines whole reference)")
    parser.add_argument("--k-max", type=int, default=None, help="max-flow's shift range (default: the conf's)")
    parser.add_argument("--tolerance", type=float, default=3, help="frames, for --test/--ref (default 3)")
    parser.add_argument("--tolerance-m", type=float, default=5.0, help="metres, for --dataset (default 5)")
    parser.add_argument("--size", type=parse_size, default=None, help="resize every frame to WxH (default: 320 wide, the test's aspect; smaller frames kept)")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"comma-separated subset of {','.join(METHODS)}")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random-within-window floor")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def read_dataset(root: Path) -> tuple[Path, list[Path], tuple[np.ndarray, list[np.ndarray]], list[str]]:
    """Frame folders, arc lengths (test, references) and reference names of a generated dataset.

    Read with json/csv only

    (``aligner`` never imports ``scenes``; the on-disk format is the contract.)
    """
    root = Path(root)
    meta_file = root / "dataset.json"
    if not meta_file.is_file():
        raise CompareError(f"dataset folder {root} has no dataset.json")
    try:
        meta = json.loads(meta_file.read_text())
    except ValueError as e:
        raise CompareError(f"{meta_file} is not valid JSON: {e}") from e
    runs = list(meta.get("runs", []))
    test = meta.get("test")
    if test not in runs:
        raise CompareError(f"dataset {root}: test run {test!r} is not among its runs {runs}")
    refs = [r for r in runs if r != test]
    if not refs:
        raise CompareError(f"dataset {root}: only the test run {test!r}, no reference")

    def arc_length(run: str) -> np.ndarray:
        run_dir = root / run
        info = run_dir / "run.json"
        try:
            complete = json.loads(info.read_text()).get("complete")
        except (OSError, ValueError):
            complete = False
        if not complete:
            raise CompareError(f"run folder {run_dir} is not a complete run (no run.json marked complete)")
        poses = run_dir / "poses.csv"
        try:
            with open(poses, newline="") as f:
                rows = list(csv.DictReader(f))
            s = np.array([float(r["s"]) for r in rows])
        except (OSError, KeyError, ValueError) as e:
            raise CompareError(f"poses file {poses} cannot be read (needs an 's' column): {e}") from e
        n = count_frames(run_dir / "frames")
        if n != len(s):
            raise CompareError(f"run {run_dir}: {n} frames but {len(s)} rows in poses.csv")
        return s

    test_s = arc_length(test)
    ref_s = [arc_length(r) for r in refs]
    return root / test / "frames", [root / r / "frames" for r in refs], (test_s, ref_s), refs


def run(args: argparse.Namespace) -> int:
    names = [n.strip() for n in args.methods.split(",") if n.strip()]
    conf = select_methods(confs[args.conf], names)
    conf["seed"] = int(args.seed)
    conf["size"] = args.size
    if args.k_max is not None:
        if args.k_max < 0:
            raise CompareError(f"--k-max must be >= 0, got {args.k_max}")
        conf["k_max"] = int(args.k_max)
    check_output_folder(args.out, "--out")  # a file as --out is an error now, not after the work
    if args.dataset is not None:
        if args.test is not None or args.ref:
            raise CompareError("give either --dataset or --test/--ref, not both")
        if args.tolerance_m < 0:
            raise CompareError(f"--tolerance-m must be >= 0, got {args.tolerance_m}")
        test, refs, (test_s, ref_s), ref_names = read_dataset(args.dataset)
        gt = GroundTruth.from_arclength(test_s, ref_s, args.tolerance_m)
        title = f"{args.dataset.name}: test {test.parent.name}, tolerance {args.tolerance_m:g} m"
    else:
        if args.test is None or not args.ref:
            raise CompareError("give --test DIR and at least one --ref DIR (or --dataset DIR)")
        if args.tolerance < 0:
            raise CompareError(f"--tolerance must be >= 0, got {args.tolerance}")
        for flag, folder in [("--test", args.test)] + [("--ref", r) for r in args.ref]:
            try:
                check_images(folder)  # an unreadable or truncated frame is named, not miscounted
            except ValueError as e:
                raise CompareError(f"{flag}: {e}") from None
        warn_same_folders(args.test, args.ref)
        # lengths before loading anything: synchronised truth needs one length
        m = count_frames(args.test)
        for r in args.ref:
            n = count_frames(r)
            if n != m:
                raise CompareError(
                    f"--ref {r} has {n} frames but --test {args.test} has {m}: synchronised ground truth "
                    "(frame j is frame j) needs sequences of one length"
                )
        test, refs, ref_names = args.test, list(args.ref), [Path(r).name for r in args.ref]
        gt = GroundTruth.identity(m, len(refs), args.tolerance)
        title = f"test {args.test.name}, tolerance ±{args.tolerance:g} frames"
    conf["k_max"], note = resources.check_folders(test, refs, args.size or default_size(test), conf["k_max"],
                                                  what="compare", colour=True)
    if note:
        print(note, file=sys.stderr)
    with OutputSet(args.out, OUTPUTS, "--out") as tmp:  # the previous set stays whole until this one is
        _, rows = main(conf, test, refs, gt=gt, out=tmp, names=ref_names, title=title, progress=not args.quiet)
    print((args.out / "table.md").read_text(), end="")
    print(f"wrote {args.out / 'table.md'}, {args.out / 'table.json'}, {args.out / 'pr.png'}")
    return 0
