"""run the max-flow aligner and the baselines on the same data; table + PR curves

    placematch compare --test DIR --ref DIR [--ref DIR ...] --out DIR [--truth FILE] [--tolerance 2]
    placematch compare --dataset DIR --out DIR [--truth FILE] [--test-run NAME] [--tolerance-m 5]

Ground truth: ``--truth FILE`` (a correspondence CSV, VPR-Bench's ``ground_truth_new.npy``
or a positions CSV, see :mod:`aligner.truth`; lengths may differ); without it, with
``--test/--ref`` the sequences are taken as synchronised (frame j is frame j, as in
Gardens Point; equal lengths needed). ``--dataset`` takes a folder in any layout of
:mod:`aligner.datasets`: generated (metric truth from ``poses.csv``), VPR-Bench
(``query/``, ``ref/``, ``ground_truth_new.npy``) or run folders plus a truth file.
Every method searches the whole reference by default (``--conf whole``, VPR-Bench's
retrieval); ``--conf same-window`` is the paper's ±5 frames around the diagonal, and a
warning names the test frames whose truth lies outside such a window.
Methods may carry their configuration: ``--methods maxflow:eta=0.3,formulation=exact,seqslam``.
Writes ``table.md``, ``table.json`` and ``pr.png`` to ``--out``.
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .. import resources
from placematch_io import add_force_argument, output_path

from ..align import ALIGN_FORMULATIONS
from ..atomic import OutputSet, check_output_folder
from ..compare import DEFAULT_CONF, METHODS, CompareError, confs, count_frames, default_size, main, select_methods, split_method_list
from ..datasets import SYNCHRONISED, DatasetRuns, open_dataset
from ..features import resolve_features
from ..metrics import GroundTruth
from ..sequences import check_images, parse_size, warn_same_folders
from ..truth import DEFAULT_TOLERANCE_FRAMES, DEFAULT_TOLERANCE_M, RunFrames, load_truth

OUTPUTS = ("table.md", "table.json", "pr.png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_argument_group("data (either --test and --ref, or --dataset)")
    src.add_argument("--test", type=Path, help="folder of test frames")
    src.add_argument("--ref", type=Path, action="append", default=[], help="folder of reference frames (repeat)")
    src.add_argument("--dataset", type=Path,
                     help="a dataset folder: generated (dataset.json), VPR-Bench (query/, ref/, ground_truth_new.npy) "
                          "or run folders plus a truth file (correspondence.csv, truth.csv or positions.csv)")
    src.add_argument("--truth", default=None,
                     help="ground-truth file: correspondence CSV (test_frame,ref_frame[,ref]), VPR-Bench "
                          "ground_truth_new.npy, or positions CSV (run,frame,x,y in metres or lat,lon); or "
                          "'synchronised': frame j is the same place in every run (the default with --test/--ref)")
    src.add_argument("--test-run", default=None, help="with --dataset: the test run (default: the layout's)")
    src.add_argument("--features", type=Path, action="append", default=[], metavar="FILE.npy",
                     help="your own (frames, D) descriptors for maxflow and nearest: one .npy per run (the test's "
                          "first, then each reference's) or one folder holding <run>.npy")
    parser.add_argument("--out", type=output_path, required=True,
                        help="output folder for table.md/json and pr.png (an existing one only if placematch wrote it, "
                             "or with --force)")
    add_force_argument(parser)
    parser.add_argument("--conf", choices=sorted(confs), default=DEFAULT_CONF,
                        help=f"which range every method searches (default {DEFAULT_CONF}): whole: the whole reference, "
                             "as VPR-Bench retrieves; same-window: ±5 frames around the diagonal (the paper's window; "
                             "on synchronised data it gives the answer away); paper: ±5, plus SeqSLAM/ABLE-M over the "
                             "whole reference as labelled rows; wide: ±100, plus every baseline over the whole "
                             "reference as labelled rows")
    parser.add_argument("--k-max", type=int, default=None,
                        help="search every method within ±K frames of the diagonal (default: the conf's; whole: none)")
    parser.add_argument("--tolerance", type=float, default=None,
                        help=f"frames (default {DEFAULT_TOLERANCE_FRAMES:g}, the common ±2 of VPR-Bench; "
                             "0 extra for VPR-Bench lists, which hold every correct frame)")
    parser.add_argument("--tolerance-m", type=float, default=None,
                        help=f"metres, for positions and generated datasets (default {DEFAULT_TOLERANCE_M:g})")
    parser.add_argument("--size", type=parse_size, default=None,
                        help="resize every frame to WxH for every method (default: native size, shrunk to 320 wide "
                             "if wider; never enlarged)")
    parser.add_argument("--eta", type=float, default=None,
                        help="max-flow's smoothness weight (default: the conf's, auto for the velocity formulation)")
    parser.add_argument("--formulation", choices=ALIGN_FORMULATIONS, default=None,
                        help="max-flow's formulation (default: the conf's, velocity; the paper's graph is the maxflow:paper row)")
    parser.add_argument("--uncoupled", action="store_true", help="max-flow without occlusion edges between references")
    parser.add_argument("--descriptor", default=None,
                        help="descriptor of max-flow and nearest (default: the conf's, hog); SeqSLAM and ABLE-M "
                             "keep their own")
    parser.add_argument("--methods", default=",".join(METHODS),
                        help=f"comma-separated subset of {','.join(METHODS)}; a method may carry options, "
                             "e.g. maxflow:eta=0.3,formulation=exact (any keyword of the method)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random-within-window floor")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _check_tolerance(flag: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and value >= 0):
        raise CompareError(f"{flag} must be a finite number >= 0, got {value}")


def _method_overrides(args: argparse.Namespace) -> dict[str, object]:
    """--eta/--formulation/--uncoupled/--descriptor as method options (checked here)."""
    out: dict[str, object] = {}
    if args.eta is not None:
        from ..network import check_eta

        try:
            out["eta"] = check_eta(args.eta)
        except ValueError as e:
            raise CompareError(f"--eta: {e}") from None
    if args.formulation is not None:
        out["formulation"] = args.formulation
    if args.uncoupled:
        out["couple_references"] = False
    if args.descriptor is not None:
        from ..descriptors import available, get_extractor, known

        if not known(args.descriptor):
            raise CompareError(f"--descriptor {args.descriptor!r} is unknown; available: {', '.join(available())}")
        if get_extractor(args.descriptor).binary:
            raise CompareError(f"--descriptor {args.descriptor!r} is binary (Hamming); max-flow's cost is cosine")
        out["descriptor"] = args.descriptor
    return out


def build_conf(args: argparse.Namespace) -> dict:
    """The comparison's configuration from the command line; every error before any work."""
    from ..compare import method_keywords

    conf = select_methods(confs[args.conf], split_method_list(args.methods))
    if args.seed < 0:
        raise CompareError(f"--seed must be a non-negative integer (the random floor's seed), got {args.seed}")
    conf["seed"] = int(args.seed)
    conf["size"] = args.size
    if args.k_max is not None:
        if args.k_max < 0:
            raise CompareError(f"--k-max must be >= 0, got {args.k_max}")
        conf["k_max"] = int(args.k_max)
    from ..compare import parse_method_spec

    overrides = _method_overrides(args)
    for label, mconf in conf["methods"].items():
        known = method_keywords(label.split(":", 1)[0]) or set()
        try:  # what a method's own spec sets (maxflow:eta=0.3) wins over the flags
            own = parse_method_spec(label)[1]
        except CompareError:
            own = {}
        if ":" in label and "=" not in label:
            # a variant named by the configuration (maxflow:paper, seqslam:whole, the demo's)
            # is a fixed, labelled row: the flags change only the shared descriptor, so
            # every max-flow row still differs from nearest neighbour by its graph alone
            own = {k for k in overrides if k != "descriptor"}
        for key, value in overrides.items():
            if key in known and key not in own and not (key == "descriptor" and label.startswith(("seqslam", "ablem"))):
                mconf[key] = value
    return conf


def _dataset_truth(ds: DatasetRuns, args: argparse.Namespace) -> GroundTruth:
    return ds.ground_truth(args.tolerance, args.tolerance_m)


def run(args: argparse.Namespace) -> int:
    conf = build_conf(args)
    _check_tolerance("--tolerance", args.tolerance)
    _check_tolerance("--tolerance-m", args.tolerance_m)
    inputs = [("--dataset", args.dataset), ("--test", args.test)] + [("--ref", r) for r in args.ref or []]
    # a file as --out, a folder of the user's or one inside an input: an error now, not after the work
    check_output_folder(args.out, "--out", OUTPUTS, args.force, inputs)
    if args.dataset is not None:
        if args.test is not None or args.ref:
            raise CompareError("give either --dataset or --test/--ref, not both")
        ds = open_dataset(args.dataset, truth=args.truth, test_run=args.test_run)
        test, refs, ref_names, test_name = ds.test, ds.references, ds.names, ds.test_name
        gt = _dataset_truth(ds, args)
        where = f"{args.dataset.name} ({ds.layout}): test {test_name}"
    else:
        if args.test is None or not args.ref:
            raise CompareError("give --test DIR and at least one --ref DIR (or --dataset DIR)")
        if args.test_run is not None:
            raise CompareError("--test-run goes with --dataset")
        for flag, folder in [("--test", args.test)] + [("--ref", r) for r in args.ref]:
            try:
                check_images(folder)  # an unreadable or truncated frame is named, not miscounted
            except ValueError as e:
                raise CompareError(f"{flag}: {e}") from None
        warn_same_folders(args.test, args.ref)
        test, refs = args.test, list(args.ref)
        from .align import display_name  # "<run>/frames" is named after its run

        ref_names, test_name = [display_name(r) for r in refs], display_name(args.test)
        if args.truth is not None and args.truth != SYNCHRONISED:
            from ..sequences import list_images

            rf = [RunFrames(n, tuple(p.name for p in list_images(f))) for n, f in zip([test_name, *ref_names], [test, *refs])]
            gt = load_truth(args.truth, rf[0], rf[1:], args.tolerance, args.tolerance_m)
        else:
            # lengths before loading anything: synchronised truth needs one length
            m = count_frames(args.test)
            for r in args.ref:
                n = count_frames(r)
                if n != m:
                    raise CompareError(
                        f"--ref {r} has {n} frames but --test {args.test} has {m}: without --truth the sequences are "
                        "taken as synchronised (frame j is frame j), which needs one length; give --truth FILE"
                    )
            tol = DEFAULT_TOLERANCE_FRAMES if args.tolerance is None else args.tolerance
            gt = GroundTruth.identity(m, len(refs), tol)
        where = f"test {test_name}"
    unit = "m" if gt.is_metric else "frames"
    title = f"{where}, tolerance ±{gt.tolerance:g} {unit}"
    features = None
    if args.features:
        runs = [(test_name, count_frames(test))] + [(n, count_frames(r)) for n, r in zip(ref_names, refs)]
        features = resolve_features(args.features, runs)
    if features is None:
        # memory from the arguments alone (frame counts, size, k_max), before any image is decoded
        k_check = conf["k_max"]
        if k_check is None:  # the whole reference: max-flow's default runs in its own band
            from ..velocity_align import common_half_width

            k_check = common_half_width(count_frames(test), [count_frames(r) for r in refs])
        k_checked, note = resources.check_folders(test, refs, args.size or default_size(test), k_check,
                                                  what="compare", colour=True)
        if conf["k_max"] is not None:
            conf["k_max"] = k_checked
        if note:
            print(note, file=sys.stderr)
    with OutputSet(args.out, OUTPUTS, "--out", args.force, inputs) as tmp:  # the previous set stays whole until this one is
        _, rows = main(conf, test, refs, gt=gt, out=tmp, names=ref_names, title=title, progress=not args.quiet,
                       features=features)
    print((args.out / "table.md").read_text(), end="")
    print(f"wrote {args.out / 'table.md'}, {args.out / 'table.json'}, {args.out / 'pr.png'}")
    return 0
