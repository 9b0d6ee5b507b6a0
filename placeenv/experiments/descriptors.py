"""Experiment 4: HOG against the other registered extractors, inside the same max-flow aligner.

The paper (V-E, Fig. 13) swaps HOG for ResNet features and finds the framework's results
follow the features. No pretrained network is installed here (no weights are downloaded),
so the comparison is between the extractors this project registers
(:func:`aligner.descriptors.available`), each turned into something the paper's cosine
cost (eq. 1) can take:

- ``hog`` (OpenCV) and ``hog-skimage``: as they are;
- ``seqslam``: SeqSLAM's 64x32 patch-normalised thumbnails as they are (``127 + z``: every
  cosine is close to 1, so this is what eq. (1) makes of them) and ``seqslam+centre``
  (``z`` alone, 127 removed);
- ``able+bits``: ABLE-M's binary LDB descriptor unpacked to +-1, where
  ``cos = 1 - 2 Hamming / D``, so the cost orders pairs exactly as the Hamming distance does;
  ``able-ii+bits`` the same on the illumination-invariant image (alpha = 0.47).

Every feature runs through max-flow and single-frame nearest neighbour in the same window
(k_max = ``"covering"``: the covering k_max + 2); SeqSLAM and ABLE-M as published run beside
them (their own features and scores, same window). The extraction speed (ms per frame, on
32 test frames, not cached) goes to the Markdown and JSON only: the CSV stays byte-identical.

Writes ``descriptors.csv/.json/.md`` and ``descriptors.png``.

    .venv/bin/python scripts/ablate_descriptors.py --conf quick --out /tmp/desc
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from aligner.descriptors import deviation_table
from placeenv.experiments.tables import fig, fmt, pick
from placematch_io.execution import Executor

from placeenv.experiments import (
    ExperimentError,
    check_entries,
    covering_k_max,
    describe_setup,
    evaluate,
    feature_spec,
    is_float_feature,
    make_setup,
    markdown_table,
    prepare_setups,
    run_baseline,
    run_maxflow,
    run_parallel,
    task_cache,
    save_figure,
    scaled_thresholds,
    scenarios,
    shared,
    write_results,
    write_text_atomic,
)
from scenes.dataset import load_dataset

COVER_MARGIN = 2

#: the features compared ("all" in a conf): every registered extractor, made cosine-ready
FEATURES: list[str | dict[str, Any]] = [
    "hog",
    "hog-skimage",
    "seqslam",
    "seqslam+centre",
    "able+bits",
    {"name": "able-ii+bits", "extractor": "able", "conf": {"illumination_invariant": True}, "transform": "bits"},
]

confs: dict[str, dict[str, Any]] = {
    "quick": {
        "scenarios": scenarios("quick", "iiith-like"),
        "features": ["hog", "seqslam+centre", "able+bits"],
        "tolerance_m": 6.0,  # default; every scenario sets its own
        "k_max": "covering",
        "eta": 0.01,
        "formulation": "paper",
        "baselines": ["seqslam", "ablem"],
        "timing_frames": 16,
    },
    "report": {
        "scenarios": scenarios("report", "iiith-like", "nordland-like"),
        "features": "all",
        "tolerance_m": 6.0,  # default; every scenario sets its own
        "k_max": "covering",
        "eta": 0.01,
        "formulation": "paper",
        "baselines": ["seqslam", "ablem"],
        "timing_frames": 32,
    },
}


def feature_list(conf: dict[str, Any]) -> list[dict[str, Any]]:
    """The conf's features as full specs (registered extractors not covered by FEATURES are added as they are)."""
    from aligner.descriptors import available

    items = conf["features"]
    if items == "all":
        items = list(FEATURES)
        covered = {feature_spec(f)["extractor"] for f in items}
        items += [e if is_float_feature(feature_spec(e)) else f"{e}+bits" for e in available() if e not in covered]
    specs = [feature_spec(f) for f in items]
    bad = [s["name"] for s in specs if not is_float_feature(s)]
    if bad:
        raise ExperimentError(f"descriptors conf: feature(s) {bad} are binary; add '+bits' to use the cosine cost")
    return specs


def check_conf(conf: dict[str, Any]) -> dict[str, Any]:
    need = {"scenarios", "features", "tolerance_m", "k_max", "eta", "formulation", "baselines", "timing_frames"}
    missing = need - set(conf)
    if missing:
        raise ExperimentError(f"descriptors conf: missing key(s) {sorted(missing)}")
    k = conf["k_max"]
    if k != "covering" and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
        raise ExperimentError(f"descriptors conf: k_max must be 'covering' or an integer >= 1, got {k!r}")
    bad = [b for b in conf["baselines"] if b not in ("seqslam", "ablem", "nearest", "random")]
    if bad:
        raise ExperimentError(f"descriptors conf: unknown baseline(s) {bad}")
    feature_list(conf)
    check_entries(conf["scenarios"], conf["tolerance_m"])
    return conf


def run_task(task: tuple[str, str, str, dict[str, Any]]) -> dict[str, Any]:
    """One task, scenario x feature x method -> a row."""
    name, feature, method, conf = task
    setup = shared()["setups"][(name, feature)]
    k = shared()["k_max"][name]
    if method == "maxflow":
        m = run_maxflow(setup, k_max=k, eta=conf["eta"], formulation=conf["formulation"])
    else:
        m = run_baseline(setup, method, {"k_max": k})
    label = feature if method in ("maxflow", "nearest") else {"seqslam": "seqslam (SAD, own)",
                                                              "ablem": "able-ii (Hamming, own)"}.get(method, "-")
    return {"scenario": name, "method": method, "feature": label, "dims": int(setup.test_desc.shape[1])
            if method in ("maxflow", "nearest") else None, "k_max": k,
            **evaluate(m, setup.gt, error_thresholds_m=shared()["thresholds"][name])}


def extraction_ms(setup, spec: dict[str, Any], frames: int) -> float:
    """Milliseconds per frame to extract ``spec`` from ``frames`` test frames (uncached)."""
    import cv2

    from aligner.descriptors import get_extractor

    ext = get_extractor(spec["extractor"], spec["conf"])
    run = load_dataset(setup.root)[setup.test]
    colour = bool(getattr(ext, "needs_colour", False))
    ims = []
    for p in run.frame_paths()[:frames]:
        im = cv2.imread(str(p), cv2.IMREAD_COLOR)
        ims.append(im[..., ::-1] if colour else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY))
    ims = np.stack(ims)
    ext(ims[:2])  # warm-up (imports, tables)
    t = time.perf_counter()
    ext(ims)
    return 1000.0 * (time.perf_counter() - t) / len(ims)


def plot(rows: list[dict[str, Any]], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aligner.plots.styles import method_style

    names = list(dict.fromkeys(r["scenario"] for r in rows))
    fig, axes = plt.subplots(1, len(names), figsize=(5.0 * len(names), 3.6), squeeze=False)
    for ax, name in zip(axes[0], names):
        sel = [r for r in rows if r["scenario"] == name]
        feats = list(dict.fromkeys(r["feature"] for r in sel if r["method"] == "maxflow"))
        x = np.arange(len(feats))
        # every method in its colour (and line style) of every other figure (aligner.plots.styles)
        for off, method in ((-0.2, "maxflow"), (0.2, "nearest")):
            vals = [next((r["p100r_paper"] for r in sel if r["method"] == method and r["feature"] == f), 0) for f in feats]
            ax.bar(x + off, vals, width=0.4, color=method_style(method).colour, label=f"{method} P@100R (paper)")
        for method in ("seqslam", "ablem"):
            v = [r["p100r_paper"] for r in sel if r["method"] == method]
            if v:
                st = method_style(method)
                ax.axhline(v[0], color=st.colour, ls="--", lw=1, label=f"{method} (own features) P@100R (paper)")
        ax.set_xticks(x)
        ax.set_xticklabels(feats, rotation=30, ha="right", fontsize=7)
        ax.set_ylim(0, 1.02)
        ax.set_title(f"{name}: precision at 100 % recall (paper)", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return save_figure(fig, path, dpi=72)


COLUMNS = ("scenario", "method", "feature", "dims", "k_max", "auc", "p100r_paper", "r100p", "r1", "mean_err_m")


def prepare(conf: dict[str, Any], *, workers: int | None, progress: bool) -> dict[str, Any]:
    """The data every task reads: a setup per (scenario, feature), k_max, thresholds; and the extraction times."""
    specs = feature_list(conf)
    first = prepare_setups(conf["scenarios"], feature=specs[0], tolerance_m=conf["tolerance_m"],
                           workers=workers, progress=progress)
    setups, speed = {}, {}
    for name, base in first.items():
        ds = load_dataset(base.root)
        for spec in specs:
            setups[(name, spec["name"])] = base if spec["name"] == specs[0]["name"] else make_setup(
                ds, test=base.test, references=list(base.references), feature=spec, tolerance_m=base.gt.tolerance,
                label=name, progress=progress)
            if (spec["name"]) not in speed:
                speed[spec["name"]] = extraction_ms(base, spec, int(conf["timing_frames"]))
    ks = {n: covering_k_max(s.gt) + COVER_MARGIN if conf["k_max"] == "covering" else int(conf["k_max"])
          for n, s in first.items()}
    return {"setups": setups, "k_max": ks, "thresholds": {n: scaled_thresholds(s) for n, s in first.items()},
            "specs": specs, "first": first, "extraction_ms": speed}


def make_tasks(conf: dict[str, Any], data: dict[str, Any]) -> list[tuple[str, str, str, dict[str, Any]]]:
    """Every independent (scenario, feature, method): each feature in max-flow and nearest, then the baselines."""
    specs, first = data["specs"], data["first"]
    tasks = [(n, s["name"], meth, conf) for n in first for s in specs for meth in ("maxflow", "nearest")]
    return tasks + [(n, specs[0]["name"], b, conf) for n in first for b in conf["baselines"]]


def write_outputs(conf: dict[str, Any], data: dict[str, Any], rows: list[dict[str, Any]],
                  out_dir: Path) -> list[dict[str, Any]]:
    """The reduce: rows -> ``descriptors.csv/.json/.md/.png`` in ``out_dir``; returns the rows."""
    specs, first, setups, speed = data["specs"], data["first"], data["setups"], data["extraction_ms"]
    out_dir = Path(out_dir)
    write_results(out_dir, "descriptors", rows, conf, {
        "features": specs, "k_max": data["k_max"], "scenarios": {n: describe_setup(s) for n, s in first.items()},
        "extraction_ms_per_frame": speed, "note": "extraction times are measured, not reproducible byte for byte"})
    speed_rows = [{"feature": f, "dims": int(setups[(next(iter(first)), f)].test_desc.shape[1]), "ms_per_frame": v}
                  for f, v in speed.items()]
    md = markdown_table(rows, COLUMNS)
    write_text_atomic(out_dir / "descriptors.md", md + "\nExtraction speed (this machine, shared cores):\n\n"
                      + markdown_table(speed_rows, digits=2))
    plot(rows, out_dir / "descriptors.png")
    print(md)
    print(markdown_table(speed_rows, digits=2))
    return rows


def main(conf: dict[str, Any], out_dir: Path, *, workers: int | None = None, progress: bool = True,
         executor: Executor | None = None, cache_dir: Path | None = None) -> list[dict[str, Any]]:
    """Run every feature x method of ``conf``; write the outputs to ``out_dir``; return the rows."""
    conf = check_conf(conf)
    data = prepare(conf, workers=workers, progress=progress)
    # the tasks read setups, k_max and thresholds only
    shared_data = {k: data[k] for k in ("setups", "k_max", "thresholds")}
    rows = run_parallel(run_task, make_tasks(conf, data), workers=workers, shared_data=shared_data,
                        desc="descriptors", progress=progress, executor=executor,
                           cache=task_cache(out_dir, conf, cache_dir))
    return write_outputs(conf, data, rows, out_dir)


# --------------------------------------------------------------------------- the report's section

#: the paper's claim (V-E) the report sets beside ours
PAPER_FIG13 = "Gardens Point: ResNet features significantly outperform HOG in the same framework."


def section(d: dict[str, Any] | None, out_dir: Path) -> str:
    """This experiment's section of RESULTS.md from its JSON output ``d`` (None: not run yet)."""
    if not d:
        return "## 4. Descriptors\n\n(no results: run `scripts/ablate_descriptors.py`)\n"
    out = ["## 4. Descriptors (Fig. 13)", ""]
    out.append(f"**The paper.** {PAPER_FIG13} No pretrained network is installed here (nothing is "
               "downloaded), so the comparison is among the registered extractors, each made usable with the "
               "cosine cost (see `scripts/ablate_descriptors.py`); SeqSLAM and ABLE-M with their own features "
               "and scores run beside them in the same window.")
    out.append("")
    out.append(fig("descriptors/descriptors.png", "P@100R per descriptor"))
    rows = d["rows"]
    table, base = [], []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        for feat in dict.fromkeys(r["feature"] for r in pick(rows, scenario=name, method="maxflow")):
            mf = pick(rows, scenario=name, feature=feat, method="maxflow")
            nn = pick(rows, scenario=name, feature=feat, method="nearest")
            table.append({"scenario": name, "feature": feat, "dims": mf[0]["dims"],
                          "max-flow P@100R": mf[0]["p100r_paper"], "max-flow AUC": mf[0]["auc"],
                          "nearest P@100R": nn[0]["p100r_paper"] if nn else None,
                          "nearest AUC": nn[0]["auc"] if nn else None,
                          "ms/frame": d.get("extraction_ms_per_frame", {}).get(feat)})
        for r in pick(rows, scenario=name):
            if r["method"] not in ("maxflow", "nearest"):
                base.append({"scenario": name, "method": r["method"], "features": r["feature"], "k_max": r["k_max"],
                             "P@100R": r["p100r_paper"], "AUC": r["auc"]})
    out.append(markdown_table(table))
    if base:
        out.append("The baselines with their own features, same window:")
        out.append("")
        out.append(markdown_table(base))
    out.append("Extraction times (`ms/frame`) are measured on this shared machine, not reproducible to the byte.")
    out.append("")
    out.append("Every descriptor against its source (`aligner.descriptors.deviation_table()`, from the extractors' "
               "docstrings):")
    out.append("")
    out.append(deviation_table())
    out.append("")
    return "\n".join(out)


def findings(d: dict[str, Any] | None) -> list[str]:
    """The measured findings of ``d`` for RESULTS.md, each sentence computed from the numbers it states."""
    if not d:
        return []
    rows, out = d["rows"], []
    for name in dict.fromkeys(r["scenario"] for r in rows):
        mf = sorted(pick(rows, scenario=name, method="maxflow"), key=lambda r: -r["p100r_paper"])
        if not mf:
            continue
        rank = [r["feature"] for r in mf]
        hog = next((r for r in mf if r["feature"] == "hog"), None)
        nn_wins = sum(1 for r in mf for n in pick(rows, scenario=name, method="nearest", feature=r["feature"])
                      if n["p100r_paper"] > r["p100r_paper"])
        txt = (f"**{name}**: max-flow P@100R by feature, best first: "
               + ", ".join(f"{r['feature']} {fmt(r['p100r_paper'])}" for r in mf) + ".")
        if hog:
            txt += f" HOG (the paper's) ranks {rank.index('hog') + 1} of {len(rank)}."
        txt += f" Nearest neighbour in the same window beats max-flow with {nn_wins} of {len(mf)} features."
        out.append(txt)
    return out
