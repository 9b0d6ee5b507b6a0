"""The main job: a scenario from nothing to every picture, in one call.

``main(confs["default"], out_dir)`` generates (or reuses from the cache) a small scenario
— three reference runs (day, dusk, winter) and a desynchronised night test run — aligns
the test run to all references at once with the max-flow network, runs SeqSLAM, ABLE-M,
nearest neighbour and the floors (random in the window, the ``diagonal`` frame j = frame j)
on the same frames, **every method in max-flow's window** (``±k_max``), SeqSLAM and ABLE-M
also over the whole reference as published, in the labelled rows ``seqslam:whole`` and
``ablem:whole``; prints the comparison table, and writes into ``out_dir``:

- ``table.md`` / ``table.json``: the paper's P@100R, AUC, R@100P, R@1 and seconds per
  method (columns by :func:`aligner.compare.format_table`'s rules);
- ``pr.png``: every method's precision-recall curve;
- ``surface.png``: the matching surface ``k*`` against ``j`` per reference (Fig. 4 idea);
- ``match_sheet.png``: test frames, their best local match in every reference, the
  global best outlined (Figs. 9 and 12);
- ``route_map.png``: TP / FP / FN along the route at the threshold that reaches
  ``route_map_recall`` (Fig. 8 uses 70 %);
- ``matches.csv``: per test frame the global and every local match;
- ``experience.graphml``: the connected experiences (one node per frame of every run);
- ``demo.json``: the configuration, seed, dataset and every figure above.

Max-flow runs with the aligner's defaults — the global formulation, one exact search over
every whole reference with no-match states and nothing to tune (the previous default,
``formulation="velocity"``, finds a band with a coarse pass and chooses eta from the
data) — and every other method searches the whole reference too, so no row wins by its
window. The paper's settings (its graph, eta = 0.01, its HOG, k_max by its rule,
half the shortest reference) are the row ``maxflow:paper``; ``maxflow:exact,uncoupled``
is the exact graph without the edges between references, beyond the paper. ``--k-max N``
puts every method in the window ``+-N`` around the diagonal instead.
"""
from __future__ import annotations

import copy
import time
from pathlib import Path
from typing import Any

import numpy as np

from aligner.atomic import write_json_atomic, write_text_atomic
from aligner.commands.align import matches_csv
from aligner.compare import confs as compare_confs
from aligner.compare import format_table, run_methods, write_outputs, Inputs
from aligner.experience_graph import build_experience_graph, write_graphml
from aligner.metrics import GroundTruth, pr_curve
from aligner.plots.match_sheet import plot_match_sheet
from aligner.plots.route_map import plot_route_map
from aligner.plots.surface import plot_surface
from aligner.sequences import ImageSequence

from .scenario import ensure_scenario, to_gray
from scenes.dataset import load_dataset


#: what the demo writes into its output folder
OUTPUTS = ("table.md", "table.json", "pr.png", "surface.png", "match_sheet.png", "route_map.png",
           "matches.csv", "experience.graphml", "demo.json")

#: the paper's own setting, shown beside the demo's in the table
PAPER_ETA = 0.01


def _compare_conf(k_max: int | None, eta: float | str, formulation: str) -> dict[str, Any]:
    # Every method over the same range: the whole reference by default (compare's "whole"
    # conf, where the aligner's default finds its own band), or +-k_max around the diagonal
    # (compare's "paper" conf, with SeqSLAM and ABLE-M as published in labelled rows).
    conf = copy.deepcopy(compare_confs["whole" if k_max is None else "paper"])
    conf["k_max"] = k_max
    methods = conf["methods"]
    if formulation == "global":  # the default: nothing to tune (no eta, no window of its own)
        methods["maxflow"] = {k: v for k, v in methods["maxflow"].items() if k != "eta"}
        methods["maxflow"]["formulation"] = "global"
    else:
        methods["maxflow"].update(eta=eta, formulation=formulation)
    variants = {"maxflow": methods["maxflow"]}
    # the paper's own settings (its graph, eta 0.01, its HOG), always its own row
    variants["maxflow:paper"] = methods["maxflow:paper"]
    # beyond the paper: one cut per column, no edges tying the references' shifts together
    variants["maxflow:exact,uncoupled"] = {**methods["maxflow:paper"], "eta": 0.3, "formulation": "exact",
                                           "couple_references": False}
    conf["methods"] = {**variants, **{k: v for k, v in methods.items() if k not in variants}}
    return conf


#: named configurations (hloc style); every key is documented in :func:`main`
confs: dict[str, dict[str, Any]] = {
    "default": {
        "scenario": "demo",
        "seed": 0,
        "size": None,  # the preset's own (160x120)
        "tolerance_m": 5.0,
        "k_max": None,  # the whole reference, for every method
        "eta": None,  # the default formulation has none; velocity's "auto", the graphs' a number
        "formulation": "global",
        "sheet_rows": 6,
        "route_map_recall": 0.7,
    },
}


def check_conf(conf: dict[str, Any]) -> dict[str, Any]:
    """The default configuration with ``conf`` merged over it; unknown keys or bad values raise."""
    base = confs["default"]
    unknown = set(conf) - set(base)
    if unknown:
        raise ValueError(f"demo conf: unknown key(s) {sorted(unknown)}; known: {sorted(base)}")
    out = {**base, **conf}
    if out["k_max"] is not None and not (isinstance(out["k_max"], int) and out["k_max"] >= 0):
        raise ValueError(f"demo conf: k_max must be None (whole reference) or an integer >= 0, got {out['k_max']!r}")
    if not (out["tolerance_m"] > 0):
        raise ValueError(f"demo conf: tolerance_m must be > 0, got {out['tolerance_m']!r}")
    if not (0 < out["route_map_recall"] <= 1):
        raise ValueError(f"demo conf: route_map_recall must be in (0, 1], got {out['route_map_recall']!r}")
    return out


def threshold_at_recall(matches, gt: GroundTruth, recall: float) -> float:
    """The smallest score threshold whose recall reaches ``recall`` (inf if none does)."""
    curve = pr_curve(matches, gt)
    hit = np.flatnonzero(curve.recall >= recall - 1e-12)
    return float(curve.thresholds[hit[0]]) if len(hit) else float("inf")


def route_map_title(test: str, target: float, threshold: float, accepted: np.ndarray, correct: np.ndarray,
                    has_true: np.ndarray, tolerance_m: float) -> str:
    """The route map's title, from what the map shows: the recall reached at the threshold.

    When no threshold reaches ``target`` recall (``threshold`` inf) every match is accepted
    and the map shows that, so the title says so rather than "at 70 % recall (threshold inf)"
    above a legend with FN = 0.
    """
    tp = int((np.asarray(accepted) & np.asarray(correct)).sum())
    n = int(np.asarray(has_true).sum())
    recall = tp / n if n else float("nan")
    if np.isfinite(threshold):
        at = f"score <= {threshold:.3f}, recall {recall:.0%} (the first threshold reaching {target:.0%})"
    else:
        at = f"every match accepted: recall {recall:.0%}, {target:.0%} is never reached"
    return f"max-flow on {test}, outcome per frame (right: within {tolerance_m:g} m)\n{at}"


def main(conf: dict[str, Any], out_dir: str | Path, *, progress: bool = True) -> dict[str, Any]:
    """Run the demo with ``conf`` (see :data:`confs`), write everything to ``out_dir``.

    Conf keys: ``scenario``/``seed``/``size`` pick the cached scenario; ``tolerance_m``
    is the ground-truth tolerance; ``k_max``, ``eta``, ``formulation`` configure the
    max-flow aligner (the baselines' windows follow ``k_max``); ``sheet_rows`` test
    frames go on the match sheet; ``route_map_recall`` picks the route map's threshold.
    Returns the record written to ``demo.json``.
    """
    conf = check_conf(conf)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    dataset_dir = ensure_scenario(conf["scenario"], conf["seed"], conf["size"], progress=progress)
    t_data = time.perf_counter() - t0
    ds = load_dataset(dataset_dir)
    test = ds[ds.test]
    refs = [ds[name] for name in ds.references]
    colour = [test.images()] + [r.images() for r in refs]
    grey = [ImageSequence(to_gray(c), source=name) for c, name in zip(colour, [ds.test, *ds.references])]
    inputs = Inputs(grey[0], grey[1:], colour[0], colour[1:], list(ds.references))
    gt = GroundTruth.from_arclength(test.s, [r.s for r in refs], conf["tolerance_m"])

    comparison = run_methods(_compare_conf(conf["k_max"], conf["eta"], conf["formulation"]), inputs, progress)
    title = f"{conf['scenario']} (seed {conf['seed']}): {ds.test} against {', '.join(ds.references)}"
    rows = write_outputs(out, comparison, gt, title)
    alignment = next(r.matches for r in comparison.runs if r.name == "maxflow")

    names = list(ds.references)
    plot_surface(alignment, out / "surface.png", names, title=f"matching surface: {title}")
    correct = gt.is_correct(alignment.best_ref, alignment.best_frame)
    plot_match_sheet(
        alignment, colour[0], colour[1:], out / "match_sheet.png",
        rows=conf["sheet_rows"], names=[ds.test, *names], correct=correct,
        title=f"max-flow matches, {ds.test} against {', '.join(names)} (right: within {conf['tolerance_m']:g} m)",
    )
    thr = threshold_at_recall(alignment, gt, conf["route_map_recall"])
    accepted = np.isfinite(alignment.score) & (alignment.score <= thr)
    plot_route_map(
        test.xy, accepted, correct, gt.has_true_match(), out / "route_map.png",
        title=route_map_title(ds.test, conf["route_map_recall"], thr, accepted, correct, gt.has_true_match(),
                              conf["tolerance_m"]),
    )
    write_text_atomic(out / "matches.csv", matches_csv(alignment, names))
    positions = {r.name: np.c_[r.xy, r.s] for r in [test, *refs]}
    graph = build_experience_graph(alignment, ds.test, names, [len(r) for r in refs], positions)
    write_graphml(graph, out / "experience.graphml")

    record = {
        "conf": conf,
        "dataset": str(dataset_dir),
        "dataset_seed": ds.meta.get("seed"),
        "test": ds.test,
        "references": names,
        "frames": {r.name: len(r) for r in [test, *refs]},
        "route_map": {"recall": conf["route_map_recall"], "threshold": thr,
                      "tp": int((accepted & correct).sum()), "fp": int((accepted & ~correct).sum()),
                      "fn": int((~accepted & gt.has_true_match()).sum())},
        "experience_graph": {"nodes": graph.number_of_nodes(), "edges": graph.number_of_edges()},
        "rows": rows,
        "seconds": {"scenario": t_data, "total": time.perf_counter() - t0},
        "outputs": sorted(OUTPUTS),
    }
    write_json_atomic(out / "demo.json", record)
    print(format_table(rows, title))
    print(f"\nwrote {', '.join(record['outputs'])} to {out} in {record['seconds']['total']:.1f} s")
    return record
