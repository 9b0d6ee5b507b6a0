"""align a test sequence to one or more references with the max-flow network

``placematch align --test DIR --ref DIR [--ref DIR ...] --out DIR`` writes, atomically:

- ``matches.csv``: one row per test frame — test frame and file, the global best match
  (reference index and name, frame and file, cost), and the local match (frame, cost)
  in every reference (``ref<i>_frame``, ``ref<i>_cost``; -1 / inf = no match);
- ``surface.png``: the matching surface over the cost volume, one panel per reference
  (not with ``--no-plot``, which also skips ``pr.png``: matplotlib is then never imported);
- ``alignment.json``: parameters, references, timings, flow value;
- with ``--graph``, ``experience.graphml``: the connected experiences (one node per frame
  of every run, temporal edges within runs, match edges with their cost);
- with ``--truth FILE`` (correspondence CSV, VPR-Bench ``ground_truth_new.npy`` or
  positions CSV, see :mod:`aligner.truth`), ``pr.png`` and the scores (R@1, P@100R (paper), AUC, P@100R (VPR_Tutorial),
  R@100P, R@K) in ``alignment.json`` and the summary; a ``correct`` column in ``matches.csv``;
- with ``--features FILE.npy`` (one per run, the test's first, or one folder of
  ``<run>.npy``), your own ``(frames, D)`` descriptors instead of ``--descriptor``
  (see :mod:`aligner.features`);

and prints a short summary. The descriptors of every folder are cached (keyed by the
frames' bytes and the extractor's name, conf and code; see :class:`aligner.features.FeatureCache`),
so aligning the same runs again decodes no frame: ``--no-cache`` or
``PLACEMATCH_FEATURE_CACHE=off`` turns that off, ``PLACEMATCH_FEATURE_CACHE=DIR`` moves it. Every bad argument is reported (exit code 2) before any
image is read.

This module stays whole although it is just over ~400 lines: it is one command (its
arguments, their checks, and the files listed above), and each of those files is written
by a function here that only this command calls; the aligning itself is
:mod:`aligner.align`.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import importlib
import io
import json
import math
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from aligner.align import ALIGN_FORMULATIONS, DEFAULT_WIDTH, PROGRESS_MIN_FRAMES, Alignment, AlignError, align, confs
from aligner.costs import check_k_max
from aligner.atomic import OutputSet, check_output_folder, write_text_atomic
from placematch_io import add_force_argument, output_path
from aligner import resources
from aligner.descriptors import available, get_extractor, known
from aligner.features import FeatureCache, FrameDigests, cache_folder, cached_descriptors, resolve_features
from aligner.network import check_eta
from aligner.sequences import (SequenceError, check_images, image_size, list_images, load_sequence,
                               parse_size, warn_same_folders, working_size)
from aligner.solvers import SOLVERS, resolve_solver

OUTPUTS = ("matches.csv", "surface.png", "alignment.json")
#: matches.csv's reason for a frame the default does not match
NO_MATCH_REASON = "no reference frame in reach stands out of its background (the path is hidden here)"
SPLIT_REASON = ("its no-match evidence falls in the upper of two separated populations of this run's frames "
                "(global_align.SPLIT_FISHER): more like the frames without a match than those with one")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--test", required=True, type=Path, help="folder of test frames")
    parser.add_argument("--ref", required=True, type=Path, action="append", help="folder of reference frames (repeat)")
    add_alignment_arguments(parser)
    parser.add_argument("--features", type=Path, action="append", default=[], metavar="FILE.npy",
                        help="your own (frames, D) float descriptors instead of --descriptor: one .npy per run "
                             "(repeat: the test's first, then each --ref's) or one folder holding <run>.npy")
    parser.add_argument("--truth", type=Path, default=None,
                        help="ground truth to score the matches: correspondence CSV, VPR-Bench ground_truth_new.npy "
                             "or positions CSV (x,y metres or lat,lon); or 'synchronised': frame j is the same place "
                             "in every run (one length); adds pr.png and the scores")
    parser.add_argument("--tolerance", type=float, default=None,
                        help="frames, with --truth (default 2 for a correspondence CSV, 0 for VPR-Bench lists)")
    parser.add_argument("--tolerance-m", type=float, default=None, help="metres, with a positions --truth (default 5)")
    parser.add_argument("--out", required=True, type=output_path,
                        help="output folder (created; an existing one only if placematch wrote it, or with --force)")
    add_force_argument(parser)
    parser.add_argument("--graph", action="store_true",
                        help="also write experience.graphml: every frame of every run, temporal and match edges")


def add_alignment_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of the alignment itself (formulation, k_max, eta, solver, descriptor,
    size, ...), shared with ``localise``."""
    parser.add_argument("--k-max", default=None,
                        help="'auto' (velocity default: a band around a coarse pass over the whole reference) or the "
                             "largest shift around the diagonal (paper/exact default: half the shortest reference)")
    parser.add_argument("--eta", default=None,
                        help="'auto' (velocity default: chosen by held-out prediction) or a number: normalised-cost "
                             "units (velocity), the occlusion weight in [0, inf] (paper/exact default 0.01)")
    parser.add_argument("--formulation", choices=ALIGN_FORMULATIONS, default="global",
                        help="global (default: sequence costs over the whole matrix, one exact search with "
                             "no-match states; nothing to tune), velocity (the previous default), paper (the "
                             "paper's graph, eqs. 2-5) or exact")
    parser.add_argument("--velocity", type=float, default=None,
                        help="velocity only: reference frames per test frame (default: estimated from the data)")
    parser.add_argument("--direction", choices=("forward", "backward"), default="forward",
                        help="velocity only: backward for references driven the other way")
    parser.add_argument("--solver", choices=SOLVERS, default="auto")
    parser.add_argument("--descriptor", default=None,
                        help="descriptor extractor (default: hog; hog-paper, the paper's, with --formulation paper)")
    parser.add_argument("--size", default=None,
                        help="WxH frames are resized to (default: native size, shrunk to 320 wide if wider; "
                             "never enlarged unless given)")
    parser.add_argument("--uncoupled", action="store_true",
                        help="no occlusion edges between references: align each reference on its own "
                             "(beyond the paper; better when the references are not synchronised)")
    parser.add_argument("--no-plot", action="store_true", help="write no PNG (surface.png, pr.png): faster")
    parser.add_argument("--no-cache", action="store_true",
                        help="describe every frame, neither reading nor writing the descriptor cache "
                             "(default: $PLACEMATCH_FEATURE_CACHE, else ~/.cache/placematch/features; "
                             "PLACEMATCH_FEATURE_CACHE=off disables it too)")


def display_name(folder: Path) -> str:
    """A reference's name: its folder, or the run above it for ``<run>/frames``."""
    folder = Path(folder)
    return folder.parent.name if folder.name == "frames" and folder.parent.name else folder.name


KNOWN_OUTPUTS = (*OUTPUTS, "pr.png", "experience.graphml")
#: the largest finite --eta: its products with costs (about 1) stay far from overflow, and
#: beyond it the smoothness term alone decides (1e308 overflowed: "eta = inf")
MAX_ETA = 1e12


def _inputs(test: Path, refs: Sequence[Path]) -> list[tuple[str, Path]]:
    return [("--test", Path(test))] + [("--ref", Path(r)) for r in refs]


def check_out_dir(out: Path, force: bool = False, test: Path | None = None, refs: Sequence[Path] = ()) -> None:
    """Prove ``out`` can receive the outputs (OSError otherwise), before any work; creates
    nothing. The output rules of :func:`placematch_io.check_output_folder`: not inside an
    input, and only an output folder placematch wrote unless ``force``."""
    check_output_folder(out, "--out", KNOWN_OUTPUTS, force, _inputs(test, refs) if test is not None else ())


def _jsonable(x: Any) -> Any:
    # the project's one converter: a non-finite float is null ("flow_value": "nan" was a
    # string where a reader expects a number or nothing)
    from aligner.atomic import jsonable

    return jsonable(x)


def matches_csv(result: Alignment, ref_names: Sequence[str], correct: np.ndarray | None = None) -> str:
    """The CSV text of ``matches.csv`` (with ``correct``, a last column 0/1 from the ground truth)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    N = result.num_references
    # the default abstains where its path goes hidden: say so per frame, and why
    matched = getattr(result, "matched", None)
    w.writerow(
        ["test_frame", "test_name", "best_ref", "best_ref_name", "best_frame", "best_frame_name", "cost"]
        + (["matched", "reason"] if matched is not None else [])
        + [f"ref{i}_{c}" for i in range(N) for c in ("frame", "cost")]
        + (["correct"] if correct is not None else [])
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
        if matched is not None:
            hidden = getattr(result, "path_ref", None) is None or result.path_ref[j] < 0
            row += [int(matched[j]), "" if matched[j] else (NO_MATCH_REASON if hidden else SPLIT_REASON)]
        for i in range(N):
            row += [int(result.local_frame[i, j]), repr(float(result.local_cost[i, j]))]
        if correct is not None:
            row.append(int(correct[j]))
        w.writerow(row)
    return buf.getvalue()


def main(conf: dict[str, Any], test: Path, refs: Sequence[Path], out: Path) -> Alignment:
    """Run the alignment with ``conf`` (keys of :data:`aligner.align.confs`, plus optional
    ``features``: ready descriptors of the test and every reference, and ``truth``: a
    :class:`~aligner.metrics.GroundTruth` to score with) and write the outputs."""
    check_out_dir(out, conf.get("force", False), test, refs)
    features = conf.get("features")
    plot = conf.get("plot", True)
    cached = not features and conf.get("cache") is not None
    # What only the end needs and costs ~0.3-1 s on one core (matplotlib's import; numba
    # and the compiled kernels of the velocity DP) is loaded on a thread while the frames
    # are decoded by threads that release the GIL, instead of after them. matplotlib's
    # import beside the descriptors only, when they are cached (a warm cache has little to
    # decode, and beside the alignment, whose numpy twins take the GIL for every short call,
    # the import made it 4x slower: 0.19 -> 0.87 s on Gardens Point); beside align() when
    # align() decodes the frames itself (no cache); at the end when features are given.
    plot_ahead = [lambda: importlib.import_module("aligner.plots.surface")] if plot else []
    decoded_in_align = not features and not cached
    with _alongside(*([lambda: importlib.import_module("aligner.velocity").load_kernel()]
                      if _compile_ahead(conf, test, refs) else [])):
        with _alongside(*(plot_ahead if cached else [])):
            described = _cached_descriptors(conf, test, refs) if cached else None
        inputs = features or (described[0] if described else None)
        with _alongside(*(plot_ahead if decoded_in_align else [])):
            result = align(
                inputs[0] if inputs else test,
                list(inputs[1:]) if inputs else list(refs),
                k_max=conf["k_max"],
                eta=conf["eta"],
                formulation=conf["formulation"],
                solver=conf["solver"],
                descriptor=conf["descriptor"],
                size=conf.get("size"),
                couple_references=(None if conf["formulation"] in ("velocity", "global")
                                   else not conf.get("uncoupled", False)),
                **({"velocity": conf.get("velocity"), "direction": conf.get("direction", "forward")}
                   if conf["formulation"] == "velocity" else {}),
            )
    if described:  # align() was given descriptors: say what they are, and what making them took
        _, seconds, info = described
        result.info.update(info)
        rest = result.info["seconds"]
        result.info["seconds"] = {**seconds, **rest, "total": rest["total"] + sum(seconds.values())}
    t_out = time.perf_counter()
    if inputs:  # frame names from the folders, not frame_000000
        result.test_names = tuple(p.name for p in list_images(test))
        result.ref_names = tuple(tuple(p.name for p in list_images(r)) for r in refs)
        result.sources = tuple(str(x) for x in (test, *refs))
    names = [display_name(r) for r in refs]
    gt = conf.get("truth")
    outputs = [o for o in OUTPUTS if plot or not o.endswith(".png")]
    outputs += (["pr.png"] if gt is not None and plot else []) + (["experience.graphml"] if conf.get("graph") else [])
    result.info["outputs"] = outputs
    # the whole set is written beside --out and renamed into place at the end: a failure
    # leaves the previous set as it was, never a new matches.csv beside an old surface.png
    with OutputSet(out, KNOWN_OUTPUTS, "--out", conf.get("force", False), _inputs(test, refs)) as tmp:
        _write_outputs(tmp, conf, result, test, refs, names, outputs, t_out)
    result.info["seconds"]["outputs"] = time.perf_counter() - t_out
    return result


def _compile_ahead(conf: dict[str, Any], test: Path, refs: Sequence[Path]) -> bool:
    """Load numba's kernels ahead, on a thread? Only for the velocity path, and only for a
    job whose numpy twins would take longer than numba's start-up (:mod:`aligner.jit`):
    a small one runs the twins, and never pays that start-up."""
    if conf["formulation"] != "velocity":
        return False
    from aligner import jit
    from aligner.velocity_align import twin_seconds

    lengths = [len(list_images(f)) for f in (test, *refs)]
    return jit.wanted(twin_seconds(lengths[0], lengths[1:]))


def _cached_descriptors(conf: dict[str, Any], test: Path, refs: Sequence[Path]
                        ) -> tuple[list[np.ndarray], dict[str, float], dict[str, Any]]:
    """Every run's descriptors, from the cache or described (and stored), exactly as
    :func:`align` would describe the folders; with the seconds of loading and describing
    and the ``info`` :func:`align` records for frames it describes itself."""
    from aligner.align import _describe  # align()'s own describing: the same chunks, hence the same bytes

    extractor = get_extractor(conf["descriptor"])
    size = conf.get("size") or working_size(*image_size(test), max_width=DEFAULT_WIDTH)
    cache = FeatureCache(conf["cache"])
    seconds = {"load": 0.0, "descriptors": 0.0}
    digests = conf.get("frame_digests") or {}

    def describe(flag: str) -> Callable[[Path, Callable[[int, bytes], None]], np.ndarray]:
        def run(folder: Path, on_bytes: Callable[[int, bytes], None]) -> np.ndarray:
            t = time.perf_counter()
            try:
                seq = load_sequence(folder, size=size, progress=len(list_images(folder)) >= PROGRESS_MIN_FRAMES,
                                    on_bytes=on_bytes)
            except SequenceError as e:
                raise AlignError(f"{flag}: {e}") from None
            seconds["load"] += time.perf_counter() - t
            return _describe(seq, extractor, display_name(folder))
        return run

    descs, hits = [], []
    for flag, folder in [("--test", test)] + [("--ref", r) for r in refs]:  # the flags the user typed
        t = time.perf_counter()
        load_before = seconds["load"]
        desc, hit = cached_descriptors(cache, Path(folder), digests.get(str(Path(folder).absolute())), extractor, size, describe(flag))
        seconds["descriptors"] += time.perf_counter() - t - (seconds["load"] - load_before)
        descs.append(desc)
        hits.append(hit)
    info = {"descriptor": conf["descriptor"], "descriptor_conf": dict(extractor.conf), "size": list(size),
            "descriptor_cache": {"folder": str(cache.folder), "hits": hits}}
    return descs, seconds, info


@contextlib.contextmanager
def _alongside(*tasks: Callable[[], object]) -> Iterator[None]:
    """Run ``tasks`` in order on a thread during the ``with`` block, and wait for them at its
    end (nothing is left running behind a caller). Their errors are left for the real use
    (the import, the call) to raise where it is reported properly."""
    def run() -> None:
        for task in tasks:
            try:
                task()
            except Exception:  # noqa: BLE001 - see the docstring
                pass

    thread = threading.Thread(target=run, name="placematch-alongside") if tasks else None
    if thread is not None:
        thread.start()
    try:
        yield
    finally:
        if thread is not None:
            thread.join()


def _write_outputs(out: Path, conf: dict[str, Any], result: Alignment, test: Path, refs: Sequence[Path],
                   names: list[str], outputs: list[str], started: float) -> None:
    # matplotlib and networkx are imported only where a picture or a graph is written: they
    # are half of this command's start-up, and a bad argument is refused before paying for them
    gt = conf.get("truth")
    features = conf.get("features")
    plot = conf.get("plot", True)
    correct = gt.is_correct(result.best_ref, result.best_frame) if gt is not None else None
    write_text_atomic(out / "matches.csv", matches_csv(result, names, correct))
    if plot:  # matplotlib (~0.3 s to import) only when a picture is written
        from aligner.plots.surface import plot_surface

        plot_surface(result, out / "surface.png", names, title=f"{display_name(test)} against {', '.join(names)}")
    if gt is not None:
        from aligner.metrics import pr_curve, summary as score_summary

        result.info["scores"] = {**score_summary(result, gt), "ground_truth": gt.describe(),
                                 "truth_file": str(conf.get("truth_file"))}
    if gt is not None and plot:
        from aligner.plots.pr import plot_pr_curves

        plot_pr_curves({"maxflow": pr_curve(result, gt)}, out / "pr.png",
                       f"{display_name(test)} against {', '.join(names)}")
    if conf.get("graph"):
        from aligner.experience_graph import build_experience_graph, write_graphml  # networkx: only for --graph

        test_name = display_name(test)
        if test_name in names:  # node ids are "<run>/<frame>": keep the runs apart
            test_name += " (test)"
        graph = build_experience_graph(result, test_name, names, result.ref_lengths)
        write_graphml(graph, out / "experience.graphml")
    # the outputs so far (everything but this JSON); main() records the whole afterwards
    result.info["seconds"]["outputs"] = time.perf_counter() - started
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
            "descriptor": "features" if features else result.info.get("descriptor"),
            "descriptor_conf": result.info.get("descriptor_conf"),
            "features": [str(f) for f in conf.get("feature_files", [])] if features else None,
            "size": result.info.get("size"),
            **{k: result.info[k] for k in ("eta_per_reference", "velocity_per_reference", "band_half_width",
                                           "d_max_per_reference", "coarse_stride_per_reference", "direction",
                                           "d_max", "hidden_cost", "jump_cost", "line_half_length", "slopes")
               if k in result.info},
            "native_size": None if features else list(image_size(test)),
        },
        "flow_value": result.flow_value,
        "double_cut_columns": result.double_cut_columns,
        **({k: result.info[k] for k in ("energy", "matched_frames", "hidden_frames", "jumps")}
           if result.formulation == "global" else {}),
        "seconds": result.info["seconds"],
        "descriptor_cache": result.info.get("descriptor_cache"),
        **({"scores": result.info["scores"]} if gt is not None else {}),
        "outputs": outputs,
        "versions": _versions(),
    }
    write_text_atomic(out / "alignment.json", json.dumps(_jsonable(record), indent=2) + "\n")


def _versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for pkg in ("placematch", "numpy", "opencv-python-headless", "PyMaxflow", "networkx", "scipy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _percentiles(x: np.ndarray, qs: Sequence[float]) -> list[float]:
    """np.percentile's default (linear) for a few ``qs`` of a 1-D array, to the bit; np.percentile
    itself imports numpy.ma (~20 ms of the command, for three numbers on the terminal)."""
    a = np.sort(np.asarray(x, dtype=np.float64))
    out = []
    for q in qs:
        pos = q / 100 * (len(a) - 1)
        i = min(int(pos), len(a) - 1)
        lo, hi, t = float(a[i]), float(a[min(i + 1, len(a) - 1)]), pos - i
        d = hi - lo
        out.append(hi - d * (1 - t) if t >= 0.5 else lo + d * t)  # numpy's _lerp, both halves
    return out


def format_score(x: float) -> str:
    """A cost on a readable scale whatever the descriptor: 4 significant digits (SeqSLAM's
    patch-normalised costs are ~5e-5, HOG's ~0.3), never rounded to 0.0000."""
    return f"{x:.4g}"


def process_seconds() -> float | None:
    """Seconds since this process started (Linux /proc), so the printed time is the wall time."""
    try:
        fields = Path("/proc/self/stat").read_text().rsplit(")", 1)[1].split()
        uptime = float(Path("/proc/uptime").read_text().split()[0])
        return max(0.0, uptime - int(fields[19]) / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return None


def _velocity_window(result: Alignment) -> str:
    """Where the velocity formulation searched: its own band around the coarse pass
    (``k_max`` auto), or the given ``--k-max`` window around the diagonal."""
    if result.info.get("k_max", "auto") == "auto":
        return f"band ±{result.k_max} frames around a coarse pass"
    return f"window ±{result.k_max} frames around the diagonal (--k-max)"


def summary(result: Alignment, names: Sequence[str], out: Path, wall: dict[str, float] | None = None) -> str:
    """A few lines for the terminal; ``wall``: ``startup``/``checks`` seconds and the ``total``
    wall time (else the aligner's own total)."""
    s = dict(result.info["seconds"])
    N = result.num_references
    if wall:
        s = {**{k: v for k, v in wall.items() if k != "total"}, **s, "total": wall["total"]}
    parts = ", ".join(f"{k.replace('_', ' ')} {v:.2f}" for k, v in s.items() if k != "total")
    counts = np.bincount(result.best_ref[result.best_ref >= 0], minlength=N)
    finite = np.isfinite(result.score)
    if finite.any():
        lo, med, hi = _percentiles(result.score[finite], (5, 50, 95))
        kind = ("margin to the best path that does not match the frame, z" if result.formulation == "global" else
                "normalised cost z" if result.formulation == "velocity" else "1 - cos")
        score = f"; score ({kind}) median {format_score(med)}, 5-95% {format_score(lo)}..{format_score(hi)}"
    else:
        score = "; no match"
    lines = [
        f"aligned {result.num_queries} test frames to {N} reference(s) "
        f"({', '.join(f'{n}: {L}' for n, L in zip(names, result.ref_lengths))}); "
        + (f"global search over the whole matrix: {result.info['matched_frames']} frames matched, "
           f"{result.info['hidden_frames']} no match, {result.info['jumps']} jumps"
           if result.formulation == "global" else
           f"k_max={result.k_max}, eta={result.eta:g}, {result.formulation} graph, solver {result.solver}"
           if result.formulation != "velocity" else
           f"velocity formulation: {_velocity_window(result)}, eta "
           f"{', '.join(f'{e:g}' for e in result.info['eta_per_reference'])} ({result.info['eta']}), velocity "
           f"{', '.join(f'{v:g}' for v in result.info['velocity_per_reference'])}, solver {result.solver}")
        + (f", frames {result.info['size'][0]}x{result.info['size'][1]}" if result.info.get("size") else ""),
        f"time {s['total']:.2f} s {'wall ' if wall else ''}({parts})"
        + (f"; flow value {result.flow_value:.6g}; columns cut twice: {result.double_cut_columns}"
           if result.formulation not in ("velocity", "global") else ""),
        "global best from: " + ", ".join(f"{n} {c}" for n, c in zip(names, counts)) + score,
    ]
    sc = result.info.get("scores")
    if sc:
        unit = sc["ground_truth"]["unit"]
        from ..metrics import METRIC_LABELS

        # compare's names (the two P@100R are different figures), defined under compare's table
        keys = [k for k in ("recall@1", "p_at_100r_paper", "auc", "r_at_100p", "p_at_100r", "recall@5") if k in sc]
        lines.append(f"scores (tolerance {sc['ground_truth']['tolerance']:g} {unit}): "
                     + ", ".join(f"{METRIC_LABELS[k]} {sc[k]:.3f}" for k in keys))
    lines.append("wrote " + ", ".join(str(out / f) for f in result.info.get("outputs", OUTPUTS)))
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    t_run = time.perf_counter()
    started = process_seconds()
    conf = conf_from_args(args)
    t_checks = time.perf_counter() - t_run
    result = main(conf, args.test, args.ref, args.out)
    wall = {"startup": started if started is not None else 0.0, "checks": t_checks}
    wall["total"] = wall["startup"] + time.perf_counter() - t_run
    print(summary(result, [display_name(r) for r in args.ref], args.out, wall))
    return 0


def conf_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The :func:`main` configuration the arguments describe, every argument and input folder
    checked (and the memory the network would need), before any image is read: errors are
    :class:`AlignError` (or another ``ValueError``/``OSError``) naming the argument."""
    conf = dict(confs[args.formulation])
    conf["solver"] = args.solver
    # the formulation's own descriptor unless one is named: `--formulation paper --eta 0.01
    # --k-max 5` is the paper's whole method, its HOG included
    args.descriptor = args.descriptor or conf["descriptor"]
    conf["descriptor"] = args.descriptor
    velocity_path = args.formulation == "velocity"
    global_path = args.formulation == "global"
    if global_path:
        for flag, given in (("--k-max", args.k_max is not None), ("--eta", args.eta is not None),
                            ("--velocity", args.velocity is not None), ("--direction", args.direction != "forward"),
                            ("--uncoupled", args.uncoupled)):
            if given:
                raise AlignError(f"{flag} does not apply to the default (--formulation global: one exact search over "
                                 "the whole matrix, nothing to tune); give --formulation velocity, paper or exact")
        if args.solver not in ("auto", "dp"):
            raise AlignError(f"--solver {args.solver} does not solve --formulation global (one exact dynamic program: "
                             "auto or dp)")
    if args.k_max is not None:
        if args.k_max == "auto":
            if not velocity_path:
                raise AlignError(f"--k-max auto needs --formulation velocity; {args.formulation} takes an integer")
            conf["k_max"] = "auto"
        else:
            try:
                k = int(args.k_max)
            except ValueError:
                raise AlignError(f"--k-max must be 'auto' or a non-negative integer, got {args.k_max!r}") from None
            conf["k_max"] = check_k_max(k, "--k-max")
    if args.eta is not None:
        if args.eta == "auto":
            if not velocity_path:
                raise AlignError(f"--eta auto needs --formulation velocity; {args.formulation} takes a number")
            conf["eta"] = "auto"
        else:
            try:
                conf["eta"] = check_eta(float(args.eta))
            except ValueError as e:
                if "could not convert" in str(e):
                    raise AlignError(f"--eta must be 'auto' or a number, got {args.eta!r}") from None
                raise AlignError(f"--eta: {e}") from None
            if velocity_path and not np.isfinite(conf["eta"]):
                raise AlignError("--eta must be finite with --formulation velocity")
            if np.isfinite(conf["eta"]) and conf["eta"] > MAX_ETA:
                # eta times a cost overflowed to inf ("eta = inf"), or made every cost vanish beside it
                raise AlignError(f"--eta {args.eta} is too large: at most {MAX_ETA:g} (costs are about 1), or inf "
                                 "where the formulation takes it")
    if not velocity_path and (args.velocity is not None or args.direction != "forward"):
        raise AlignError("--velocity and --direction apply to --formulation velocity only")
    if velocity_path and args.uncoupled:
        print("note: --uncoupled is implied: the velocity formulation aligns every reference on its own", file=sys.stderr)
    if args.velocity is not None and not (0 < args.velocity < 100):
        raise AlignError(f"--velocity must be in (0, 100) reference frames per test frame, got {args.velocity}")
    conf["velocity"] = args.velocity
    conf["direction"] = args.direction
    if not known(args.descriptor):
        raise AlignError(f"--descriptor {args.descriptor!r} is unknown; available: {', '.join(available())}")
    if getattr(get_extractor(args.descriptor), "binary", False):
        raise AlignError(f"--descriptor {args.descriptor!r} is binary (Hamming); the max-flow cost is cosine")
    conf["size"] = parse_size(args.size) if args.size is not None else None
    conf["graph"] = args.graph
    conf["plot"] = not args.no_plot
    conf["uncoupled"] = args.uncoupled
    if velocity_path:
        if args.solver not in ("auto", "dp", "maxflow", "networkx"):
            raise AlignError(f"--solver {args.solver} does not solve the velocity formulation; use auto, dp, maxflow or networkx")
    elif not global_path:
        resolve_solver(args.solver, 1 if args.uncoupled and args.solver in ("auto", "dp") else len(args.ref))
    no_cache = getattr(args, "no_cache", False)
    if args.features and no_cache:
        raise AlignError("--no-cache: with --features no frame is described, so nothing is cached")
    # the cache's folder is settled here (a bad PLACEMATCH_FEATURE_CACHE is an argument error)
    # and goes with the conf, so localise's workers use the folder this command chose
    folder = None if args.features else cache_folder(not no_cache)
    conf["cache"] = str(folder) if folder is not None else None
    if global_path:
        # what cannot fit is refused from the listings and headers alone, before any frame
        # is read (checking and hashing 10^6 frame files took minutes)
        try:
            resources.check_global_inputs(args.test, args.ref, conf["size"], features=args.features or None,
                                          descriptor=args.descriptor, max_width=DEFAULT_WIDTH)
        except ValueError as e:  # ResourceError included: localise names the test run of an AlignError
            raise AlignError(str(e)) from None
    frames, digests = {}, {}
    for flag, folder in [("--test", args.test)] + [("--ref", r) for r in args.ref]:
        try:
            # the bytes read to check every frame are hashed too when a cache will be asked
            if conf["cache"] is not None:
                frames[folder], digests[str(Path(folder).absolute())] = FrameDigests(conf["cache"]).hash_images(folder)
            else:
                frames[folder] = check_images(folder)
        except ValueError as e:
            raise AlignError(f"{flag}: {e}") from None
    conf["frame_digests"] = digests
    warn_same_folders(args.test, args.ref)
    names = [display_name(r) for r in args.ref]
    if args.graph and len(set(names)) < len(names):
        raise AlignError(f"--graph: reference run names must be distinct (node ids are <run>/<frame>), got {names}")
    runs = [(display_name(f), len(frames[f])) for f in [args.test, *args.ref]]
    if args.features:
        if args.size is not None:
            raise AlignError("--size resizes frames; with --features no frame is described")
        conf["features"] = resolve_features(args.features, runs)
        conf["feature_files"] = list(args.features)
    for flag, v in (("--tolerance", args.tolerance), ("--tolerance-m", args.tolerance_m)):
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise AlignError(f"{flag} must be a finite number >= 0, got {v}")
    from aligner.datasets import SYNCHRONISED

    if args.truth is not None and str(args.truth) == SYNCHRONISED:
        # as in compare: frame j is the same place in every run (Gardens Point, Nordland)
        from aligner.metrics import GroundTruth
        from aligner.truth import DEFAULT_TOLERANCE_FRAMES

        if args.tolerance_m is not None:
            raise AlignError(f"--tolerance-m is for positions; --truth {SYNCHRONISED} judges in frames (--tolerance)")
        m = runs[0][1]
        for r, (_, n) in zip(args.ref, runs[1:]):
            if n != m:
                raise AlignError(f"--truth {SYNCHRONISED}: --ref {r} has {n} frames but --test {args.test} has {m}; "
                                 "synchronised runs have one length (give a truth file instead)")
        tol = DEFAULT_TOLERANCE_FRAMES if args.tolerance is None else args.tolerance
        conf["truth"] = GroundTruth.identity(m, len(args.ref), tol)
        conf["truth_file"] = SYNCHRONISED
    elif args.truth is not None:
        from aligner.truth import RunFrames, load_truth

        rf = [RunFrames(name, tuple(p.name for p in frames[f])) for (name, _), f in zip(runs, [args.test, *args.ref])]
        conf["truth"] = load_truth(args.truth, rf[0], rf[1:], args.tolerance, args.tolerance_m)
        conf["truth_file"] = args.truth
    elif args.tolerance is not None or args.tolerance_m is not None:
        raise AlignError("--tolerance/--tolerance-m need --truth FILE")
    # the other formulations' memory from the arguments alone (frame counts, size, k_max),
    # before any image is decoded (the default's was checked before any frame was read)
    if not global_path:
        size = conf["size"] or working_size(*image_size(args.test), max_width=DEFAULT_WIDTH)
    if velocity_path and conf["k_max"] == "auto":
        # the velocity path's network is its band, not the whole reference: estimate that
        from aligner.velocity_align import common_half_width

        band = common_half_width(runs[0][1], [n for _, n in runs[1:]])
        resources.check_folders(args.test, args.ref, size, band, what="align", solver="velocity", k_given=False,
                                formulation="exact", couple_references=False)
    elif not global_path:
        conf["k_max"], note = resources.check_folders(
            args.test, args.ref, size, conf["k_max"], what="align", solver=args.solver,
            formulation="exact" if velocity_path else args.formulation,
            couple_references=False if velocity_path else not args.uncoupled)
        if note:
            print(note, file=sys.stderr)
    conf["force"] = bool(getattr(args, "force", False))
    check_out_dir(args.out, conf["force"], args.test, args.ref)
    return conf
