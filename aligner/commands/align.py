"""align a test sequence to one or more references with the max-flow network

``placematch align --test DIR --ref DIR [--ref DIR ...] --out DIR`` writes, atomically:

- ``matches.csv``: one row per test frame — test frame and file, the global best match
  (reference index and name, frame and file, cost), and the local match (frame, cost)
  in every reference (``ref<i>_frame``, ``ref<i>_cost``; -1 / inf = no match);
- ``surface.png``: the matching surface over the cost volume, one panel per reference;
- ``alignment.json``: parameters, references, timings, flow value;
- with ``--graph``, ``experience.graphml``: the connected experiences (one node per frame
  of every run, temporal edges within runs, match edges with their cost);

and prints a short summary. Every bad argument is reported (exit code 2) before any
image is read.
"""
from __future__ import annotations

import argparse
import csv
import io
import json
import math
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from aligner.align import DEFAULT_WIDTH, Alignment, AlignError, align, confs
from aligner.costs import check_k_max
from aligner.atomic import OutputSet, check_output_folder, write_text_atomic
from aligner import resources
from aligner.descriptors import available, get_extractor
from aligner.network import FORMULATIONS, check_eta
from aligner.sequences import check_images, image_size, parse_size, warn_same_folders
from aligner.solvers import SOLVERS, resolve_solver

OUTPUTS = ("matches.csv", "surface.png", "alignment.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--test", required=True, type=Path, help="folder of test frames")
    parser.add_argument("--ref", required=True, type=Path, action="append", help="folder of reference frames (repeat)")
    parser.add_argument("--k-max", type=int, default=None, help="largest shift (default: half the shortest reference)")
    parser.add_argument("--eta", type=float, default=0.01, help="occlusion weight, in [0, inf] (default 0.01)")
    parser.add_argument("--formulation", choices=FORMULATIONS, default="paper")
    parser.add_argument("--solver", choices=SOLVERS, default="auto")
    parser.add_argument("--descriptor", default="hog", help=f"descriptor extractor (default hog)")
    parser.add_argument("--size", default=None, help="WxH frames are resized to (default: 320 wide, test's aspect)")
    parser.add_argument("--out", required=True, type=Path, help="output folder (created)")
    parser.add_argument("--uncoupled", action="store_true",
                        help="no occlusion edges between references: align each reference on its own "
                             "(beyond the paper; better when the references are not synchronised)")
    parser.add_argument("--graph", action="store_true",
                        help="also write experience.graphml: every frame of every run, temporal and match edges")


def display_name(folder: Path) -> str:
    """A reference's name: its folder, or the run above it for ``<run>/frames``."""
    folder = Path(folder)
    return folder.parent.name if folder.name == "frames" and folder.parent.name else folder.name


def check_out_dir(out: Path) -> None:
    """Prove ``out`` can receive the outputs (OSError otherwise), before any work; creates nothing."""
    check_output_folder(out, "--out")


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        x = float(x)
        return x if math.isfinite(x) else str(x)  # "inf" / "nan": JSON has no infinity
    if isinstance(x, Path):
        return str(x)
    return x


def matches_csv(result: Alignment, ref_names: Sequence[str]) -> str:
    """The CSV text of ``matches.csv``."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    N = result.num_references
    w.writerow(
        ["test_frame", "test_name", "best_ref", "best_ref_name", "best_frame", "best_frame_name", "cost"]
        + [f"ref{i}_{c}" for i in range(N) for c in ("frame", "cost")]
    )
    for j in range(result.num_queries):
        r, f = int(result.best_ref[j]), int(result.best_frame[j])
        row: list[Any] = [
            j,
            result.test_names[j] if result.test_names else "",
            r,
            ref_names[r] if r >= 0 else "",
            f,
            result.ref_names[r][f] if r >= 0 and f >= 0 and result.ref_names else "",
            repr(float(result.score[j])),
        ]
        for i in range(N):
            row += [int(result.local_frame[i, j]), repr(float(result.local_cost[i, j]))]
        w.writerow(row)
    return buf.getvalue()


def main(conf: dict[str, Any], test: Path, refs: Sequence[Path], out: Path) -> Alignment:
    """Run the alignment with ``conf`` (keys of :data:`aligner.align.confs`) and write the outputs."""
    check_out_dir(out)
    result = align(
        test,
        list(refs),
        k_max=conf["k_max"],
        eta=conf["eta"],
        formulation=conf["formulation"],
        solver=conf["solver"],
        descriptor=conf["descriptor"],
        size=conf.get("size"),
        couple_references=not conf.get("uncoupled", False),
    )
    names = [display_name(r) for r in refs]
    outputs = list(OUTPUTS) + (["experience.graphml"] if conf.get("graph") else [])
    result.info["outputs"] = outputs
    # the whole set is written beside --out and renamed into place at the end: a failure
    # leaves the previous set as it was, never a new matches.csv beside an old surface.png
    with OutputSet(out, (*OUTPUTS, "experience.graphml"), "--out") as tmp:
        _write_outputs(tmp, conf, result, test, refs, names, outputs)
    return result


def _write_outputs(out: Path, conf: dict[str, Any], result: Alignment, test: Path, refs: Sequence[Path],
                   names: list[str], outputs: list[str]) -> None:
    # imported here: matplotlib and networkx are half of this command's start-up, and a bad
    # argument should be refused (exit 2) before paying for them
    from aligner.experience_graph import build_experience_graph, write_graphml
    from aligner.plots.surface import plot_surface

    write_text_atomic(out / "matches.csv", matches_csv(result, names))
    plot_surface(result, out / "surface.png", names, title=f"{display_name(test)} against {', '.join(names)}")
    record = {
        "test": str(test),
        "references": [{"index": i, "name": n, "folder": str(r), "frames": int(L)} for i, (n, r, L) in enumerate(zip(names, refs, result.ref_lengths))],
        "test_frames": result.num_queries,
        "params": {
            "k_max": result.k_max,
            "eta": result.eta,
            "formulation": result.formulation,
            "couple_references": result.info.get("couple_references", True),
            "solver_requested": conf["solver"],
            "solver": result.solver,
            "descriptor": result.info.get("descriptor"),
            "descriptor_conf": result.info.get("descriptor_conf"),
            "size": result.info.get("size"),
        },
        "flow_value": result.flow_value,
        "double_cut_columns": result.double_cut_columns,
        "seconds": result.info["seconds"],
        "outputs": outputs,
        "versions": _versions(),
    }
    write_text_atomic(out / "alignment.json", json.dumps(_jsonable(record), indent=2) + "\n")
    if conf.get("graph"):
        test_name = display_name(test)
        if test_name in names:  # node ids are "<run>/<frame>": keep the runs apart
            test_name += " (test)"
        graph = build_experience_graph(result, test_name, names, result.ref_lengths)
        write_graphml(graph, out / "experience.graphml")


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("placematch", "numpy", "opencv-python-headless", "PyMaxflow", "networkx", "scipy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def summary(result: Alignment, names: Sequence[str], out: Path) -> str:
    """A few lines for the terminal."""
    s = result.info["seconds"]
    N = result.num_references
    parts = ", ".join(f"{k.replace('_', ' ')} {v:.2f}" for k, v in s.items() if k != "total")
    counts = np.bincount(result.best_ref[result.best_ref >= 0], minlength=N)
    finite = np.isfinite(result.score)
    lines = [
        f"aligned {result.num_queries} test frames to {N} reference(s) "
        f"({', '.join(f'{n}: {L}' for n, L in zip(names, result.ref_lengths))}); "
        f"k_max={result.k_max}, eta={result.eta:g}, {result.formulation} graph, solver {result.solver}",
        f"time {s['total']:.2f} s ({parts}); flow value {result.flow_value:.6g}; "
        f"columns cut twice: {result.double_cut_columns}",
        "global best from: " + ", ".join(f"{n} {c}" for n, c in zip(names, counts))
        + (f"; median score {np.median(result.score[finite]):.4f}" if finite.any() else "; no match"),
        "wrote " + ", ".join(str(out / f) for f in result.info.get("outputs", OUTPUTS)),
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    # Everything is checked here, before any image is read (errors -> exit 2).
    conf = dict(confs["paper"])
    conf["formulation"] = args.formulation
    conf["solver"] = args.solver
    conf["descriptor"] = args.descriptor
    if args.k_max is not None:
        conf["k_max"] = check_k_max(args.k_max, "--k-max")
    try:
        conf["eta"] = check_eta(args.eta)
    except ValueError as e:
        raise AlignError(f"--eta: {e}") from None
    if args.descriptor not in available():
        raise AlignError(f"--descriptor {args.descriptor!r} is unknown; available: {', '.join(available())}")
    if getattr(get_extractor(args.descriptor), "binary", False):
        raise AlignError(f"--descriptor {args.descriptor!r} is binary (Hamming); the max-flow cost is cosine")
    conf["size"] = parse_size(args.size) if args.size is not None else None
    conf["graph"] = args.graph
    conf["uncoupled"] = args.uncoupled
    resolve_solver(args.solver, 1 if args.uncoupled and args.solver in ("auto", "dp") else len(args.ref))
    for flag, folder in [("--test", args.test)] + [("--ref", r) for r in args.ref]:
        try:
            check_images(folder)
        except ValueError as e:
            raise AlignError(f"{flag}: {e}") from None
    warn_same_folders(args.test, args.ref)
    names = [display_name(r) for r in args.ref]
    if args.graph and len(set(names)) < len(names):
        raise AlignError(f"--graph: reference run names must be distinct (node ids are <run>/<frame>), got {names}")
    # memory from the arguments alone (frame counts, size, k_max), before any image is decoded
    size = conf["size"]
    if size is None:
        w, h = image_size(args.test)
        size = (DEFAULT_WIDTH, max(1, round(DEFAULT_WIDTH * h / w)))
    conf["k_max"], note = resources.check_folders(
        args.test, args.ref, size, conf["k_max"], what="align", solver=args.solver, formulation=args.formulation,
        couple_references=not args.uncoupled)
    if note:
        print(note, file=sys.stderr)
    check_out_dir(args.out)
    result = main(conf, args.test, args.ref, args.out)
    print(summary(result, [display_name(r) for r in args.ref], args.out))
    return 0
