"""Online agents of PlaceMatch-v0 side by side: the default alignment online ("global"), the
max-flow velocity tracker ("maxflow") and single-frame nearest neighbour ("nearest").

Per case and agent one full traversal (``start="first"``), scored by the env's truth:
precision and recall of the committed answers, R@1 (the top answer, committed or not, correct
on the frames that have a true match), PR AUC over the agent's confidences, the share of
abstentions on frames with and without a true match, and the agent's own time per step (the
median of ``act()``; compiling happens once, in the first steps, and is not what a step costs).

Cases (:data:`CASES`): the demo scenario (night against its three references, and against
the day run alone: the pair ``tests/placeenv/test_demo.py`` compares max-flow and nearest
on), Gardens Point Walking (night_right and day_right against day_left, synchronised, +-2
frames), Nordland's first half (winter against summer, synchronised, and re-timed: the
winter run at double speed; and a test longer than the map, whose last third has no true
match). The re-timed folders are links to ``../shared/data`` frames written under ``--work``
with their correspondence CSV; nothing is copied.

Usage::

    .venv/bin/python scripts/compare_agents.py --out docs/results/agents            # every case
    .venv/bin/python scripts/compare_agents.py --cases demo-day gp-night --out /tmp/x
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"
#: the agents compared, in table order
AGENTS = ("global", "maxflow", "nearest")
#: the results page keeps what follows this line (the findings, written by hand) when rewritten
NOTES_MARK = "<!-- notes: written by hand, kept when the table is regenerated -->"


def _synchronised(folder: str, test: str, refs: list[str]) -> Callable[[Path], dict[str, Any]]:
    def make(work: Path) -> dict[str, Any]:
        return {"dataset": {"root": str(DATA / folder), "truth": "synchronised", "test_run": test}, "test_run": test,
                "references": refs}
    return make


def _retimed(name: str, test_frames: Callable[[int], np.ndarray], ref_frames: Callable[[int], np.ndarray]) -> Callable[[Path], dict[str, Any]]:
    """Nordland winter (re-timed by ``test_frames``) against summer (``ref_frames``): links and a truth CSV."""
    def make(work: Path) -> dict[str, Any]:
        src = DATA / "nordland_trimmed_first_half"
        summer, winter = sorted((src / "summer").iterdir()), sorted((src / "winter").iterdir())
        n = len(summer)
        t_idx, r_idx = test_frames(n), ref_frames(n)
        root = work / name
        if not (root / "correspondence.csv").is_file():
            for run, files, idx in (("summer", summer, r_idx), ("winter", winter, t_idx)):
                (root / run).mkdir(parents=True, exist_ok=True)
                for k, i in enumerate(idx):
                    link = root / run / f"{k:05d}.png"
                    if not link.exists():
                        link.symlink_to(files[int(i)])
            where = {int(src_i): k for k, src_i in enumerate(r_idx)}  # source frame -> reference frame
            lines = ["test_frame,ref_frame"] + [f"{k},{where[int(i)]}" for k, i in enumerate(t_idx) if int(i) in where]
            tmp = root / "correspondence.csv.tmp"
            tmp.write_text("\n".join(lines) + "\n")
            tmp.rename(root / "correspondence.csv")
        return {"dataset": {"root": str(root), "truth": str(root / "correspondence.csv"), "test_run": "winter"},
                "test_run": "winter", "references": ["summer"]}
    return make


#: case name -> (what it is, a function of the work folder giving the env's keyword arguments)
CASES: dict[str, tuple[str, Callable[[Path], dict[str, Any]]]] = {
    "demo": ("demo scenario, night vs day + dusk + winter, 10 m", lambda work: {"scenario": "demo"}),
    "demo-day": ("demo scenario, night vs day, 10 m", lambda work: {"scenario": "demo", "references": ["day"]}),
    "gp-night": ("Gardens Point, night_right vs day_left, +-2 frames",
                 _synchronised("gardens_point_walking", "night_right", ["day_left"])),
    "gp-day": ("Gardens Point, day_right vs day_left, +-2 frames",
               _synchronised("gardens_point_walking", "day_right", ["day_left"])),
    "nordland": ("Nordland, winter vs summer, 1,788 frames, +-2 frames",
                 _synchronised("nordland_trimmed_first_half", "winter", ["summer"])),
    "nordland-2x": ("Nordland, winter at 2x (894 frames) vs summer, +-2 frames",
                    _retimed("nordland-2x", lambda n: np.arange(0, n, 2), lambda n: np.arange(n))),
    "nordland-longer": ("Nordland, winter 1,200 frames vs summer's first 800 (last third: no match)",
                        _retimed("nordland-longer", lambda n: np.arange(0, 1200), lambda n: np.arange(0, 800))),
}


def run_case(env_kwargs: dict[str, Any], agent_name: str, config: dict[str, Any] | None = None) -> dict[str, Any]:
    """One full traversal of ``agent_name`` -> its figures (see the module docstring)."""
    import gymnasium as gym

    import placeenv  # noqa: F401
    from placeenv.agents import make_agent
    from placeenv.wrappers import LocalisationScore

    env = LocalisationScore(gym.make("PlaceMatch-v0", obs_type="descriptor", start="first", progress=False, **env_kwargs))
    agent = make_agent(agent_name, config)
    obs, info = env.reset(seed=0)
    agent.reset(info["map"], info)
    times = []
    while True:
        t0 = time.perf_counter()
        action = agent.act(obs, info)
        times.append(time.perf_counter() - t0)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    s, rows = info["localisation"], env.rows
    env.close()
    has = np.array([r["has_match"] for r in rows], bool)
    abst = np.array([r["abstain"] for r in rows], bool)
    correct = np.array([r["correct"] for r in rows], bool)
    share = lambda x: float(x.mean()) if len(x) else math.nan  # noqa: E731
    return {"steps": len(rows), "precision": s["precision"], "recall": s["recall"], "r_at_1": share(correct[has]),
            "auc": s.get("auc", math.nan), "abstained": share(abst), "abstained_matched": share(abst[has]),
            "abstained_no_match": share(abst[~has]), "no_match_frames": int((~has).sum()),
            "ms_per_step": 1e3 * float(np.median(times)), "descriptor": info["map"].descriptor
            if hasattr(info.get("map"), "descriptor") else None}


def fmt(v: Any, spec: str = "{:.3f}") -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else spec.format(v)


def table(results: dict[str, dict[str, dict[str, Any]]]) -> str:
    head = ("| case | agent | steps | precision | recall | R@1 | PR AUC | abstained | abstained (matched) | "
            "abstained (no match) | ms / step |")
    lines = [head, "|" + "---|" * 2 + "---:|" * 9]
    for case, per in results.items():
        for agent, r in per.items():
            lines.append(f"| {case} | {agent} | {r['steps']} | {fmt(r['precision'])} | {fmt(r['recall'])} | "
                         f"{fmt(r['r_at_1'])} | {fmt(r['auc'])} | {fmt(r['abstained'])} | {fmt(r['abstained_matched'])} | "
                         f"{fmt(r['abstained_no_match'])} ({r['no_match_frames']}) | {fmt(r['ms_per_step'], '{:.2f}')} |")
    return "\n".join(lines)


def plot(results: dict[str, dict[str, dict[str, Any]]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aligner.atomic import save_figure

    cases = list(results)
    agents = list(next(iter(results.values())))
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), dpi=110)
    width = 0.8 / len(agents)
    for ax, key, label in ((axes[0], "r_at_1", "R@1"), (axes[1], "precision", "precision (committed answers)")):
        for k, a in enumerate(agents):
            vals = [results[c][a][key] for c in cases]
            ax.bar(np.arange(len(cases)) + k * width, vals, width, label=a)
        ax.set_xticks(np.arange(len(cases)) + width * (len(agents) - 1) / 2, cases, rotation=30, ha="right", fontsize=8)
        ax.set(ylim=(0, 1.02), ylabel=label)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path, dpi=fig.dpi)


def write_page(results: dict[str, dict[str, dict[str, Any]]], cases: list[str], configs: dict[str, Any] | None,
               out: Path) -> None:
    """``global_agent.md`` (the table, kept notes) and ``global_agent.png`` from the results."""
    plot(results, out / "global_agent.png")
    page = out / "global_agent.md"
    notes = page.read_text().split(NOTES_MARK, 1)[1] if page.is_file() and NOTES_MARK in page.read_text() else "\n"
    import placematch_io

    placematch_io.write_text_atomic(page, "\n".join([
        "## Online agents: the default alignment online (`global`) against max-flow and nearest neighbour (issue 24)", "",
        f"Written by `scripts/compare_agents.py --out {out}` (seed 0, one full traversal per case, descriptor "
        "observations, each agent at its defaults"
        + (f"; settings {configs}" if configs and any(configs.values()) else "") + "). Cases:", "",
        *[f"- `{c}`: {CASES[c][0]}" for c in cases], "",
        "R@1: the top answer (committed or not) correct on frames with a true match; precision and recall: the "
        "committed answers (the env's TP / (TP + FP) and TP / frames with a true match); abstained (no match): the "
        "share of frames without a true match it abstained on (their count in brackets); ms / step: median time of "
        "`act()`.", "",
        table(results), "", "![R@1 and precision per case](results/agents/global_agent.png)", "", NOTES_MARK + notes.rstrip("\n") + "\n"]))


def main(cases: list[str], out: Path, work: Path, agents: tuple[str, ...] = AGENTS,
         configs: dict[str, dict[str, Any]] | None = None) -> dict[str, dict[str, dict[str, Any]]]:
    from tqdm import tqdm

    from scenes.dataset import write_json_atomic

    unknown = [c for c in cases if c not in CASES]
    if unknown:
        raise ValueError(f"unknown case(s) {unknown}; cases: {', '.join(CASES)}")
    results: dict[str, dict[str, dict[str, Any]]] = {}
    with tqdm(total=len(cases) * len(agents), desc="compare_agents", unit="run") as bar:
        for case in cases:
            kwargs = CASES[case][1](work)
            results[case] = {}
            for a in agents:
                bar.set_postfix_str(f"{case} {a}")
                results[case][a] = run_case(kwargs, a, (configs or {}).get(a))
                bar.update()
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "global_agent.json", {"cases": {c: CASES[c][0] for c in cases}, "agents": list(agents),
                                                  "configs": configs or {}, "seed": 0, "results": results})
    write_page(results, cases, configs, out)
    print(table(results))
    return results


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="+", default=list(CASES), help=f"cases ({', '.join(CASES)}; default all)")
    p.add_argument("--agents", nargs="+", default=list(AGENTS))
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="AGENT.KEY=VALUE")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--reuse", action="store_true", help="rewrite the page and figure from --out's global_agent.json")
    p.add_argument("--work", type=Path, default=Path("/tmp/placematch-compare-agents"),
                   help="where the re-timed cases' links and truth files go (never the data folder)")
    args = p.parse_args()
    from placeenv.commands.run_agent import parse_settings

    if args.reuse:
        saved = json.loads((args.out / "global_agent.json").read_text())
        write_page(saved["results"], list(saved["results"]), saved["configs"], args.out)
        print(table(saved["results"]))
        raise SystemExit(0)
    main(args.cases, args.out, args.work, tuple(args.agents), parse_settings(args.settings, args.agents))
