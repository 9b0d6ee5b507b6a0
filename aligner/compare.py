"""Max-flow against every baseline on the same data, one table and one PR figure.

``main(confs["same-window"], test, references, gt, out)`` runs the max-flow aligner on all
references at once and every baseline (SeqSLAM and ABLE-M over all references and on each
reference alone, nearest neighbour, random-within-window), scores them all with the same
ground truth and writes ``table.md``, ``table.json`` and ``pr.png`` to ``out``.

The named configurations differ in the search range given to the baselines:

- ``same-window``: every method searches ``j + k``, ``|k| <= k_max`` (default ``k_max = 5``);
  the fair comparison of what sequence matching adds inside one range;
- ``paper``: as in the paper's Fig. 11: max-flow with ``k_max = 5``, SeqSLAM and ABLE-M as
  published (OpenSeqSLAM / OpenABLE search the whole reference), nearest neighbour and the
  random floor inside max-flow's window;
- ``wide``: ``k_max = 100`` for max-flow and the whole reference for every baseline, where
  the window no longer does the matching's work (with ``k_max = 5`` and a 3-frame tolerance
  a random guess inside the window is right ~64 % of the time on synchronised data).

A method's ``k_max`` may be ``"same"`` (max-flow's ``k_max``), ``None`` (whole reference)
or a number. A method key may name a variant after a colon, e.g. ``"maxflow:eta=0.5"`` or
``"seqslam:no-ce"``: the part before the colon picks the method, the key's dict is its
configuration, and the key is its label in the table. Everything except the ``seconds`` column is deterministic for a given seed.
"""
from __future__ import annotations

import copy
import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
from tqdm import tqdm

from . import atomic
from .atomic import write_text_atomic
from .baselines import get_baseline, load_colour
from .matches import Matches
from .metrics import GroundTruth, GroundTruthError, pr_curve, summary
from .sequences import ImageSequence, list_images, load_sequence, read_image

#: frames wider than this are shrunk to it (aspect kept) unless a size is given, as in ``align``
DEFAULT_WIDTH = 320

#: every method `compare` knows: the aligner and the baselines
METHODS = ("maxflow", "seqslam", "ablem", "nearest", "random")


def base_method(key: str) -> str:
    """``"maxflow:eta=0.5"`` -> ``"maxflow"``: a key after ``:`` names a variant with its own conf."""
    return key.split(":", 1)[0]

_BASE: dict[str, Any] = {
    "k_max": 5,
    "size": None,
    "seed": 0,
    "methods": {
        "maxflow": {"eta": 0.01, "formulation": "paper", "solver": "auto", "descriptor": "hog"},
        "seqslam": {"k_max": "same"},
        "ablem": {"k_max": "same"},
        "nearest": {"k_max": "same"},
        "random": {"k_max": "same"},
    },
    # methods also run on each reference alone (as published), besides "best over references"
    "per_reference": ["seqslam", "ablem"],
}


def _variant(**methods_k: Any) -> dict[str, Any]:
    conf = copy.deepcopy(_BASE)
    for name, k in methods_k.items():
        if name == "k_max":
            conf["k_max"] = k
        else:
            conf["methods"][name]["k_max"] = k
    return conf


#: named configurations (see the module docstring)
confs: dict[str, dict[str, Any]] = {
    "same-window": _variant(),
    "paper": _variant(seqslam=None, ablem=None),
    "wide": _variant(k_max=100, seqslam=None, ablem=None, nearest=None, random=None),
}


class CompareError(ValueError):
    """Bad input to a comparison (unknown method, mismatched lengths, ...); the message names it."""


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
        """One JSON-friendly row per run: AUC, P@100R, R@100P, R@1/5/10, seconds, window."""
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
                "window": "whole" if run.k_max is None else f"±{run.k_max}",
                **{k: v for k, v in s.items() if k != "method"},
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


def check_conf(conf: Mapping[str, Any]) -> dict[str, Any]:
    """A configuration merged over the defaults; unknown methods or keys are errors."""
    unknown = set(conf) - set(_BASE)
    if unknown:
        raise CompareError(f"compare: unknown configuration key(s) {sorted(unknown)}; known: {sorted(_BASE)}")
    out = copy.deepcopy(_BASE)
    for k, v in conf.items():
        out[k] = copy.deepcopy(v)
    bad = [m for m in out["methods"] if base_method(m) not in METHODS]
    if bad:
        raise CompareError(f"compare: unknown method(s) {bad}; choose from {list(METHODS)}")
    if not out["methods"]:
        raise CompareError("compare: no methods to run")
    bad = [m for m in out["per_reference"] if m not in out["methods"]]
    if bad:
        raise CompareError(f"compare: per_reference names method(s) {bad} that are not run")
    k = out["k_max"]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise CompareError(f"compare: k_max must be an integer >= 0, got {k!r}")
    return out


def select_methods(conf: dict[str, Any], names: Sequence[str]) -> dict[str, Any]:
    """``conf`` restricted to the named methods (in the given order); unknown names are errors."""
    bad = [n for n in names if base_method(n) not in METHODS]
    if bad:
        raise CompareError(f"compare: unknown method(s) {bad}; choose from {list(METHODS)}")
    missing = [n for n in names if n not in conf["methods"]]
    if missing:
        raise CompareError(f"compare: method(s) {missing} have no configuration here")
    out = copy.deepcopy(conf)
    out["methods"] = {n: conf["methods"][n] for n in names}
    out["per_reference"] = [n for n in conf["per_reference"] if n in names]
    return out


@dataclass
class Inputs:
    """The frames every method reads: grey at one size, colour where ABLE-M needs it."""

    test: ImageSequence
    references: list[ImageSequence]
    test_colour: np.ndarray | None
    references_colour: list[np.ndarray] | None
    names: list[str]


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
) -> Inputs:
    """Load the test and the references once (grey at ``size``, default :func:`default_size`).

    Colour frames (for ABLE-M's illumination-invariant image) come from folders or from
    ``(n, H, W, 3)`` arrays; without them ``test_colour`` is ``None``.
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
    return Inputs(
        grey[0], grey[1:],
        colours[0] if colours else None, colours[1:] if colours else None,
        _unique_names(list(names)),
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
    if w <= DEFAULT_WIDTH:
        return int(w), int(h)
    return DEFAULT_WIDTH, max(1, int(round(DEFAULT_WIDTH * h / w)))


def _resize_colour(stack: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    stack = np.asarray(stack, dtype=np.uint8)
    if (stack.shape[2], stack.shape[1]) == tuple(size):
        return stack
    return np.stack([cv2.resize(im, tuple(size), interpolation=cv2.INTER_AREA) for im in stack])


def _resolve_k(k: Any, k_max: int, who: str) -> int | None:
    if k == "same":
        return int(k_max)
    if k is None or k == "whole":
        return None
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
        raise CompareError(f"compare: {who} k_max must be 'same', None or an integer >= 0, got {k!r}")
    return int(k)


def _run_maxflow(inputs: Inputs, refs: list[int], mconf: dict[str, Any], k_max: int) -> Matches:
    # imported here: the aligner is the heaviest dependency and the baselines work without it
    from .align import align

    opts = {k: v for k, v in mconf.items() if k != "k_max"}
    return align(inputs.test, [inputs.references[i] for i in refs], k_max=k_max, **opts)


def _run_baseline(name: str, inputs: Inputs, refs: list[int], mconf: dict[str, Any], k: int | None, seed: int) -> Matches:
    opts = dict(mconf)
    opts["k_max"] = k
    if name == "random":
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
    return get_baseline(name).match(inputs.test, [inputs.references[i] for i in refs], opts)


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
    for label, key, refs in tqdm(jobs, desc="compare", unit="run", disable=not progress):
        mconf = dict(conf["methods"][key] or {})
        name = base_method(key)
        if name == "maxflow":
            k = _resolve_k(mconf.get("k_max", "same"), conf["k_max"], key)
            if k is None:
                raise CompareError(f"compare: {key} needs a finite k_max (the network's size is 2 k_max + 1 levels)")
        else:
            k = _resolve_k(mconf.get("k_max", "same"), conf["k_max"], key)
        t0 = time.perf_counter()
        if name == "maxflow":
            m = _run_maxflow(inputs, refs, mconf, k)
        else:
            m = _run_baseline(name, inputs, refs, mconf, k, int(conf["seed"]))
        runs.append(Run(label, key, refs, k, time.perf_counter() - t0, m))
    return Comparison(runs, list(inputs.names), conf, {"test_frames": len(inputs.test),
                                                       "reference_frames": [len(r) for r in inputs.references],
                                                       "frame_size": list(inputs.test.size)})


# -- output --------------------------------------------------------------------------------
TABLE_COLUMNS = (
    ("name", "method"), ("window", "window"), ("auc", "AUC"), ("p_at_100r", "P@100R"),
    ("r_at_100p", "R@100P"), ("recall@1", "R@1"), ("seconds", "seconds"),
)


def format_table(rows: Sequence[Mapping[str, Any]], title: str | None = None) -> str:
    """Rows as a Markdown table (the columns of :data:`TABLE_COLUMNS`)."""
    head = "| " + " | ".join(h for _, h in TABLE_COLUMNS) + " |"
    sep = "|" + "|".join("---" if k in ("name", "window") else "---:" for k, _ in TABLE_COLUMNS) + "|"
    lines = [f"### {title}", ""] if title else []
    lines += [head, sep]
    for r in rows:
        cells = []
        for k, _ in TABLE_COLUMNS:
            v = r.get(k)
            cells.append(f"{v:.3f}" if isinstance(v, float) and k != "seconds" else
                         f"{v:.2f}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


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
    tolerance: float = 3,
    names: Sequence[str] | None = None,
    title: str | None = None,
    progress: bool = True,
) -> tuple[Comparison, list[dict[str, Any]]]:
    """Run the comparison and score it; write the table and figure to ``out`` if given.

    Without ``gt`` the sequences are taken as synchronised (frame ``j`` is frame ``j``,
    Gardens Point style), judged with ``tolerance`` frames; their lengths must then agree.
    """
    conf = check_conf(conf)
    inputs = load_inputs(test, references, conf["size"], colour=True, names=names)
    m = len(inputs.test)
    if gt is None:
        lengths = [len(r) for r in inputs.references]
        bad = [(inputs.names[i], n) for i, n in enumerate(lengths) if n != m]
        if bad:
            raise CompareError(
                f"compare: synchronised ground truth needs sequences of one length, but the test has {m} frames "
                f"and {', '.join(f'{n} has {k}' for n, k in bad)}"
            )
        gt = GroundTruth.identity(m, len(lengths), tolerance)
    if gt.num_queries != m or gt.num_references != len(inputs.references):
        raise GroundTruthError(
            f"compare: ground truth is for {gt.num_queries} test frames and {gt.num_references} references, "
            f"the data has {m} and {len(inputs.references)}"
        )
    if not gt.has_true_match().any():
        raise GroundTruthError("compare: ground truth is empty (no test frame has a true match)")
    comparison = run_methods(conf, inputs, progress)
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
]
