"""Max-flow against every baseline on the same data, one table and one PR figure.

``main(confs["whole"], test, references, gt, out)`` runs the max-flow aligner on all
references at once and every baseline (SeqSLAM and ABLE-M over all references and on each
reference alone, nearest neighbour, the random-within-window floor and the trivial
``diagonal``), scores them all with the same ground truth and writes ``table.md``,
``table.json`` and ``pr.png`` to ``out``.

**Every method searches the same range** (``j + k``, ``|k| <= k_max``) in every named
configuration; a run over another range is its own, labelled row (``seqslam:whole``):

- ``whole`` (the default, :data:`DEFAULT_CONF`): every method over the whole reference,
  VPR-Bench's retrieval setting (max-flow's velocity default finds its own band);
- ``same-window``: every method inside ``±k_max`` (default ``k_max = 5``, the paper's); on
  synchronised data the window gives the answer away, and where the truth lies outside
  it :func:`window_warnings` says so before the run;
- ``paper``: the paper's Fig. 11 setting (``k_max = 5``, eta = 0.01, the paper's graph and
  its HOG, ``hog-paper``), every method inside ``±5``, plus SeqSLAM and ABLE-M as published
  (OpenSeqSLAM / OpenABLE search the whole reference) as the labelled rows
  ``seqslam:whole`` and ``ablem:whole``;
- ``wide``: ``k_max = 100`` for every method, plus the labelled whole-reference rows of
  every baseline; where the window no longer does the matching's work (with ``k_max = 5``
  and a 3-frame tolerance a random guess inside the window is right ~64 % of the time on
  synchronised data).

Every configuration runs the floors: ``random`` (a uniform guess in the window) and
``diagonal`` (test frame ``j`` = reference frame ``j``, right by construction on
frame-synchronised truth). Max-flow and nearest neighbour share one descriptor
(``hog-paper``), so their difference is what the flow network adds.

A method's ``k_max`` may be ``"same"`` (max-flow's ``k_max``), ``None`` (whole reference)
or a number. A method key may name a variant after a colon, e.g. ``"maxflow:eta=0.5"`` or
``"seqslam:no-ce"``: the part before the colon picks the method, the key's dict is its
configuration, and the key is its label in the table.

The method configurations (:data:`confs`, method specs on the command line) live in
:mod:`aligner.compare_confs` and the table rules in :mod:`aligner.tables`; both are
re-exported here.

Tables (:func:`format_table`) follow the rules of :data:`TABLE_COLUMNS`: the paper's P@100R
(named so), VPR_Tutorial's AUC, R@100P and P@100R, recall@K only for the K every row's
method offers candidates for (ten each, fewer in a narrow window), and no column that is the
same for every row (those are named under the table). Everything except the ``seconds``
column is deterministic for a given seed.
"""
from __future__ import annotations

import platform
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from . import atomic
from .atomic import write_text_atomic
from .baselines import get_baseline, load_colour
from .compare_confs import (DEFAULT_CONF, DESCRIPTOR, FEATURE_METHODS, METHODS, CompareError, base_method, check_conf, confs,
                            method_keywords, parse_method_spec, parse_value, select_methods, split_method_list)
from .matches import Matches
from .metrics import GroundTruth, GroundTruthError, pr_curve, summary
from .sequences import ImageSequence, list_images, load_sequence, read_image, working_size
from .tables import TABLE_COLUMNS, format_table, table_columns, window_label
from .truth import DEFAULT_TOLERANCE_FRAMES


#: frames wider than this are shrunk to it (aspect kept) unless a size is given, as in ``align``
DEFAULT_WIDTH = 320


@dataclass
class Run:
    """One method's matches on some references, and how long it took."""

    name: str  # table label, e.g. "seqslam[day_right]"
    method: str
    references: list[int]
    k_max: int | None
    seconds: float
    matches: Matches


@dataclass
class Comparison:
    """All runs of one comparison; score them with :meth:`evaluate` under any ground truth."""

    runs: list[Run]
    reference_names: list[str]
    conf: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)

    def evaluate(self, gt: GroundTruth) -> list[dict[str, Any]]:
        """One JSON-friendly row per run: both P@100R, AUC, R@100P, R@1/5/10, candidates, seconds, window.

        ``candidates`` is how many ranked matches per query the method offers (recall@K beyond
        it is only its R@candidates): ten for every method (:mod:`aligner.candidates`), fewer
        where the window holds fewer suppressed places.
        """
        rows = []
        for run in self.runs:
            g = gt if len(run.references) == gt.num_references else gt.subset(run.references)
            s = summary(run.matches, g)
            refs = "all" if len(run.references) == len(self.reference_names) and len(run.references) > 1 else (
                "+".join(self.reference_names[i] for i in run.references)
            )
            rows.append({
                "name": run.name,
                "method": run.method,
                "references": refs,
                "window": window_label(run),
                **{k: v for k, v in s.items() if k != "method"},
                "candidates": candidates(run.matches),
                "seconds": run.seconds,
            })
        return rows

    def curves(self, gt: GroundTruth) -> dict[str, Any]:
        """PR curve of every run, by table label."""
        out = {}
        for run in self.runs:
            g = gt if len(run.references) == gt.num_references else gt.subset(run.references)
            out[run.name] = pr_curve(run.matches, g)
        return out


def candidates(matches: Matches) -> int:
    """Ranked candidates a method offers a query (the most any query gets; 1 without a ranking).

    Unfilled ranks (``-1``: fewer candidates than ``top_k``, e.g. a reference shorter than
    ten places 3 frames apart) do not count.
    """
    if matches.ranked_ref is None:
        return 1
    return max(1, int((matches.ranked_ref >= 0).sum(axis=1).max(initial=0)))


@dataclass
class Inputs:
    """The frames every method reads: grey at one size, colour where ABLE-M needs it."""

    test: ImageSequence
    references: list[ImageSequence]
    test_colour: np.ndarray | None
    references_colour: list[np.ndarray] | None
    names: list[str]
    #: ready ``(n, D)`` descriptors of the test and every reference (``--features``), or None
    features: list[np.ndarray] | None = None


def _unique_names(names: Sequence[str]) -> list[str]:
    out, seen = [], {}
    for n in names:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}#{seen[n]}")
    return out


def load_inputs(
    test: str | Path | ImageSequence | np.ndarray,
    references: Sequence[str | Path | ImageSequence | np.ndarray],
    size: tuple[int, int] | None = None,
    colour: bool = True,
    names: Sequence[str] | None = None,
    features: Sequence[np.ndarray] | None = None,
) -> Inputs:
    """Load the test and the references once (grey at ``size``, default :func:`default_size`).

    Colour frames (for ABLE-M's illumination-invariant image) come from folders or from
    ``(n, H, W, 3)`` arrays; without them ``test_colour`` is ``None``. ``features``: ready
    descriptors (test first) that max-flow and nearest use instead of describing frames;
    their row counts must equal the frame counts.
    """
    if not references:
        raise CompareError("compare: no reference sequence given")
    sources = [test, *references]
    if size is None:
        size = default_size(test)
    grey = [load_sequence(s, size) for s in sources]
    colours: list[np.ndarray] | None = [] if colour else None
    if colour:
        for s in sources:
            if isinstance(s, (str, Path)):
                colours.append(load_colour(s, size))
            elif isinstance(s, np.ndarray) and s.ndim == 4 and s.shape[-1] == 3:
                colours.append(_resize_colour(s, size))
            else:
                colours = None
                break
    if names is None:
        names = [Path(s).name if isinstance(s, (str, Path)) else f"ref{i}" for i, s in enumerate(references)]
    if len(names) != len(references):
        raise CompareError(f"compare: {len(names)} reference names for {len(references)} references")
    if features is not None:
        features = [np.asarray(f) for f in features]
        bad = [(i, len(f), len(g)) for i, (f, g) in enumerate(zip(features, grey)) if len(f) != len(g)]
        if len(features) != len(grey) or bad:
            raise CompareError(f"compare: features must be one (frames, D) array per sequence (test first) with one "
                               f"row per frame; got {len(features)} for {len(grey)} sequences, mismatches {bad}")
    return Inputs(
        grey[0], grey[1:],
        colours[0] if colours else None, colours[1:] if colours else None,
        _unique_names(list(names)), features,
    )


def default_size(test: str | Path | ImageSequence | np.ndarray) -> tuple[int, int]:
    """At most :data:`DEFAULT_WIDTH` wide with the test's aspect ratio (as ``align`` does).

    Reads one file at most; smaller frames keep their size.
    """
    if isinstance(test, ImageSequence):
        w, h = test.size
    elif isinstance(test, (str, Path)):
        h, w = read_image(list_images(Path(test))[0]).shape
    else:
        arr = np.asarray(test)
        if arr.ndim < 3 or 0 in arr.shape:
            raise CompareError(f"compare: test frames must be (n, H, W[, 3]), got shape {arr.shape}")
        h, w = arr.shape[1], arr.shape[2]
    return working_size(int(w), int(h), max_width=DEFAULT_WIDTH)


def _resize_colour(stack: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    stack = np.asarray(stack, dtype=np.uint8)
    if (stack.shape[2], stack.shape[1]) == tuple(size):
        return stack
    return np.stack([cv2.resize(im, tuple(size), interpolation=cv2.INTER_AREA) for im in stack])


def _resolve_k(k: Any, k_max: int | None, who: str) -> int | None:
    if k == "same":
        return None if k_max is None else int(k_max)
    if k is None or k == "whole":
        return None
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise CompareError(f"compare: {who} k_max must be 'same', None or an integer >= 0, got {k!r}")
    return int(k)


def _run_maxflow(inputs: Inputs, refs: list[int], mconf: dict[str, Any], k_max: int | None) -> Matches:
    # imported here: the aligner is the heaviest dependency and the baselines work without it
    from .align import align

    opts = {k: v for k, v in mconf.items() if k != "k_max"}
    if opts.get("formulation", "global") == "global":
        # the default searches every whole reference at once: a window is not its to take
        k_max = None
    elif k_max is None:
        # the whole reference: the velocity path's own band ("auto"); the paper's rule
        # (half the shortest reference) for the paper's graphs
        k_max = "auto" if opts.get("formulation", "velocity") == "velocity" else None
    if inputs.features is not None:
        for k in ("descriptor", "descriptor_conf", "size"):
            opts.pop(k, None)
        return align(inputs.features[0], [inputs.features[1 + i] for i in refs], k_max=k_max, **opts)
    # the frames are loaded at the comparison's size already: align must not resize them again
    opts["size"] = opts.get("size") or inputs.test.size
    return align(inputs.test, [inputs.references[i] for i in refs], k_max=k_max, **opts)


def _run_baseline(name: str, inputs: Inputs, refs: list[int], mconf: dict[str, Any], k: int | None, seed: int) -> Matches:
    opts = dict(mconf)
    opts["k_max"] = k
    if name in ("random", "diagonal"):  # no image looked at: the lengths only
        opts.setdefault("seed", seed)
        return get_baseline(name).match(len(inputs.test), [len(inputs.references[i]) for i in refs], opts)
    if name == "ablem":
        dconf = {**get_baseline("ablem").default_conf["descriptor_conf"], **(opts.get("descriptor_conf") or {})}
        opts["descriptor_conf"] = dconf
        if dconf.get("illumination_invariant"):
            if inputs.test_colour is None:
                raise CompareError(
                    "compare: ABLE-M's illumination-invariant image needs colour frames (folders or (n, H, W, 3) "
                    "arrays); give colour input or set methods.ablem.descriptor_conf.illumination_invariant=False"
                )
            return get_baseline(name).match(inputs.test_colour, [inputs.references_colour[i] for i in refs], opts)
    if inputs.features is not None and name == "nearest":
        opts.pop("descriptor_conf", None)
        return get_baseline(name).match(inputs.features[0], [inputs.features[1 + i] for i in refs], opts)
    return get_baseline(name).match(inputs.test, [inputs.references[i] for i in refs], opts)


def truth_in_window(gt: GroundTruth, ref_lengths: Sequence[int], k: int) -> np.ndarray:
    """``(m,)`` bool: some correct frame of some reference lies in test frame ``j``'s window ``j ± k``."""
    m = gt.num_queries
    j = np.arange(m)
    inside = np.zeros(m, dtype=bool)
    for i, n in enumerate(ref_lengths):
        ref = np.full(m, i, dtype=np.int64)
        for off in range(-int(k), int(k) + 1):
            f = j + off
            valid = (f >= 0) & (f < n)
            inside |= valid & gt.is_correct(ref, np.clip(f, 0, n - 1))
    return inside


def window_warnings(conf: Mapping[str, Any], gt: GroundTruth, ref_lengths: Sequence[int]) -> list[str]:
    """One line per window of ``conf`` that leaves test frames' true matches outside it.

    A method searching ``j ± k`` cannot match a frame whose truth lies elsewhere (a
    desynchronised run, a reference that starts later): without this line the table would
    only show zeros ("Same for every row ...") and leave the reader to guess why. The
    diagonal (``k = 0``, a floor by design) is not checked.
    """
    conf = check_conf(conf)
    windows: dict[int, list[str]] = {}
    for key, mconf in conf["methods"].items():
        if base_method(key) == "diagonal":
            continue
        k = _resolve_k((mconf or {}).get("k_max", "same"), conf["k_max"], key)
        if k is not None:
            windows.setdefault(k, []).append(key)
    positives = gt.has_true_match()
    n_pos = int(positives.sum())
    out = []
    for k, keys in sorted(windows.items()):
        if k >= max(ref_lengths) + gt.num_queries:
            continue  # the window covers every reference frame of every test frame
        outside = int((positives & ~truth_in_window(gt, ref_lengths, k)).sum())
        if outside:
            out.append(f"compare: warning: {outside} of {n_pos} test frames have no true match within ±{k} frames of "
                       f"the diagonal, so {', '.join(keys)} cannot match them (at most R@1 "
                       f"{(n_pos - outside) / n_pos:.3f}); search the whole reference (--conf whole, no --k-max)")
    return out


def run_methods(conf: Mapping[str, Any], inputs: Inputs, progress: bool = True) -> Comparison:
    """Run every configured method (and the per-reference runs) on the loaded inputs."""
    conf = check_conf(conf)
    n = len(inputs.references)
    all_refs = list(range(n))
    jobs: list[tuple[str, str, list[int]]] = []
    for name in conf["methods"]:
        jobs.append((name, name, all_refs))
        if name in conf["per_reference"] and n > 1:
            jobs += [(f"{name}[{inputs.names[i]}]", name, [i]) for i in all_refs]
    runs = []
    frame_sizes: dict[str, Any] = {}  # what each method was given: [W, H], or "features"
    for label, key, refs in tqdm(jobs, desc="compare", unit="run", disable=not progress):
        mconf = dict(conf["methods"][key] or {})
        name = base_method(key)
        k = _resolve_k(mconf.get("k_max", "same"), conf["k_max"], key)
        t0 = time.perf_counter()
        # a library's warning (numpy's "All-NaN slice encountered" from the DAG's hidden
        # cost) names no method: caught per run and said again with the run's label
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            if name == "maxflow":
                m = _run_maxflow(inputs, refs, mconf, k)
            else:
                m = _run_baseline(name, inputs, refs, mconf, k, int(conf["seed"]))
        seconds = time.perf_counter() - t0
        for text in dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught):
            print(f"compare: {label}: {text}", file=sys.stderr)
        runs.append(Run(label, key, refs, k, seconds, m))
        used_features = inputs.features is not None and name in FEATURE_METHODS
        frame_sizes[label] = "features" if used_features else list(m.info.get("size") or inputs.test.size)
    return Comparison(runs, list(inputs.names), conf, {"test_frames": len(inputs.test),
                                                       "reference_frames": [len(r) for r in inputs.references],
                                                       "frame_size": list(inputs.test.size),
                                                       "frame_size_per_method": frame_sizes})


# -- output --------------------------------------------------------------------------------


def write_json_atomic(path: Path, data: Any) -> Path:
    """JSON (sorted keys, 2-space indent; numpy values as plain numbers) written atomically."""
    return atomic.write_json_atomic(path, atomic.jsonable(data))


def versions() -> dict[str, str]:
    """Versions of what produced a result (recorded with it)."""
    import cv2
    import scipy

    return {"python": platform.python_version(), "numpy": np.__version__, "scipy": scipy.__version__,
            "opencv": cv2.__version__}


def write_outputs(
    out: str | Path, comparison: Comparison, gt: GroundTruth, title: str | None = None, stem: str = "table"
) -> list[dict[str, Any]]:
    """Write ``<stem>.md``, ``<stem>.json`` and ``pr.png`` (``<stem>_pr.png`` for other stems)."""
    from .plots.pr import plot_pr_curves

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows = comparison.evaluate(gt)
    write_text_atomic(out / f"{stem}.md", format_table(rows, title))
    write_json_atomic(out / f"{stem}.json", {
        "title": title,
        "rows": rows,
        "ground_truth": gt.describe(),
        "references": comparison.reference_names,
        "conf": comparison.conf,
        "seed": comparison.conf["seed"],
        "inputs": comparison.info,
        "versions": versions(),
    })
    plot_pr_curves(comparison.curves(gt), out / ("pr.png" if stem == "table" else f"{stem}_pr.png"), title)
    return rows


def main(
    conf: Mapping[str, Any],
    test: str | Path | ImageSequence | np.ndarray,
    references: Sequence[str | Path | ImageSequence | np.ndarray],
    gt: GroundTruth | None = None,
    out: str | Path | None = None,
    tolerance: float = DEFAULT_TOLERANCE_FRAMES,
    names: Sequence[str] | None = None,
    title: str | None = None,
    progress: bool = True,
    features: Sequence[np.ndarray] | None = None,
) -> tuple[Comparison, list[dict[str, Any]]]:
    """Run the comparison and score it; write the table and figure to ``out`` if given.

    Without ``gt`` the sequences are taken as synchronised (frame ``j`` is frame ``j``,
    Gardens Point style), judged with ``tolerance`` frames; their lengths must then agree.
    """
    conf = check_conf(conf)
    inputs = load_inputs(test, references, conf["size"], colour=True, names=names, features=features)
    m = len(inputs.test)
    if gt is None:
        lengths = [len(r) for r in inputs.references]
        bad = [(inputs.names[i], n) for i, n in enumerate(lengths) if n != m]
        if bad:
            raise CompareError(
                f"compare: synchronised ground truth needs sequences of one length, but the test has {m} frames "
                f"and {', '.join(f'{n} has {k}' for n, k in bad)}; give the ground truth (aligner.truth)"
            )
        gt = GroundTruth.identity(m, len(lengths), tolerance)
    if gt.num_queries != m or gt.num_references != len(inputs.references):
        raise GroundTruthError(
            f"compare: ground truth is for {gt.num_queries} test frames and {gt.num_references} references, "
            f"the data has {m} and {len(inputs.references)}"
        )
    if not gt.has_true_match().any():
        raise GroundTruthError("compare: ground truth is empty (no test frame has a true match)")
    window_notes = window_warnings(conf, gt, [len(r) for r in inputs.references])
    for line in window_notes:
        print(line, file=sys.stderr)
    comparison = run_methods(conf, inputs, progress)
    comparison.info["window_warnings"] = window_notes
    if out is not None:
        rows = write_outputs(out, comparison, gt, title)
    else:
        rows = comparison.evaluate(gt)
    return comparison, rows


def count_frames(folder: str | Path) -> int:
    """Frames in a folder (no decoding), to check lengths before any work."""
    return len(list_images(Path(folder)))


__all__ = [
    "METHODS", "confs", "CompareError", "Comparison", "Inputs", "Run", "check_conf", "select_methods",
    "load_inputs", "run_methods", "format_table", "write_outputs", "main", "count_frames",
    # re-exported from compare_confs / tables, where they live
    "DEFAULT_CONF", "DESCRIPTOR", "FEATURE_METHODS", "base_method", "truth_in_window", "window_warnings", "parse_value", "split_method_list", "parse_method_spec",
    "method_keywords", "TABLE_COLUMNS", "table_columns", "window_label",
]
