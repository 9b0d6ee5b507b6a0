"""run agents in PlaceMatch-v0 and print their scored summaries side by side"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import placematch_io
from placematch_io import add_force_argument, output_path
from typing import Any

from aligner.metrics import METRIC_DEFINITIONS, METRIC_LABELS

#: rows of the printed table: (summary key, label, format); ``{unit}`` is the errors' unit
#: (metres, or frames on a frame-list truth); the metric names are compare's (aligner.metrics)
TABLE_ROWS = (
    ("precision", "precision", "{:.3f}"),
    ("recall", "recall", "{:.3f}"),
    ("auc", METRIC_LABELS["auc"], "{:.3f}"),
    ("precision_at_full_recall", METRIC_LABELS["p_at_100r"], "{:.3f}"),
    ("recall_at_full_precision", METRIC_LABELS["r_at_100p"], "{:.3f}"),
    ("mean_error_m", "mean error ({unit})", "{:.2f}"),
    ("median_error_m", "median error ({unit})", "{:.2f}"),
    ("within_5m", "within 5 {unit}", "{:.3f}"),
    ("within_10m", "within 10 {unit}", "{:.3f}"),
    ("within_15m", "within 15 {unit}", "{:.3f}"),
    ("tp", "TP", "{:d}"),
    ("fp", "FP", "{:d}"),
    ("fn", "FN", "{:d}"),
    ("tn", "TN", "{:d}"),
    ("steps", "steps", "{:d}"),
    ("reward", "total reward", "{:.1f}"),
    ("steps_per_s", "steps/s", "{:.0f}"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from ..agents import AGENTS

    parser.add_argument("agents", nargs="*", metavar="AGENT", help=f"agents to run: {', '.join(AGENTS)}")
    parser.add_argument("--model", type=Path, default=None, metavar="PATH.zip",
                        help="a policy saved by scripts/train_agent.py, or a plain SB3 PPO zip trained on PlaceMatchWindowed-v0 (its defaults), run as agent 'ppo' (needs the [rl] extra)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument("--scenario", default=None, help="scenes preset, generated on first use and cached (default: demo)")
    src.add_argument("--dataset", type=Path, default=None,
                     help="a dataset folder written by scenes, a VPR-Bench folder, or a folder of run folders")
    parser.add_argument("--truth", default=None,
                        help="with --dataset: its ground truth, as in compare: a correspondence CSV, VPR-Bench "
                             "ground_truth_new.npy or positions CSV, or 'synchronised' (frame j is the same place "
                             "in every run); default: the folder's own")
    parser.add_argument("--scenario-seed", type=int, default=0, help="seed of the scenario (default 0)")
    parser.add_argument("--size", default=None, help="frame size WxH of a generated scenario (preset default)")
    parser.add_argument("--references", nargs="+", default=None, metavar="RUN",
                        help="reference runs (default: every run but the test)")
    parser.add_argument("--test-run", default=None, metavar="RUN", help="the test run (default: the dataset's)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes per agent (default 1)")
    parser.add_argument("--seed", type=int, default=0, help="episode e is reset with seed SEED+e (default 0)")
    parser.add_argument("--start", choices=("first", "random"), default=None,
                        help="episode start: the first test frame (a full traversal) or a seeded random one; default: "
                             "first for one episode, random for several (episode e seeded SEED+e: different starts, "
                             "the same ones every time)")
    parser.add_argument("--episode-length", type=int, default=None, help="frames per episode (default: to the end)")
    parser.add_argument("--obs-type", choices=("auto", "image", "descriptor"), default="auto",
                        help="observation type; auto = descriptor unless an agent needs images")
    parser.add_argument("--tolerance", type=float, default=10.0, help="a match is correct within this many metres (default 10); a dataset whose truth lists frames "
                             "(VPR-Bench, correspondence CSV) judges by its own ±frames")
    parser.add_argument("--set", dest="settings", action="append", default=[], metavar="AGENT.KEY=VALUE",
                        help="agent option, e.g. maxflow.window=12 (value parsed as JSON when it can be)")
    parser.add_argument("--out", type=output_path, default=None,
                        help="folder for summary.json, one per-step CSV log per agent and pr_curves.png (an existing "
                             "one only if placematch wrote it, or with --force)")
    add_force_argument(parser)


def parse_settings(settings: list[str], agents: list[str]) -> dict[str, dict[str, Any]]:
    """``["maxflow.window=12"]`` -> ``{"maxflow": {"window": 12}}``, checked against the agents run."""
    out: dict[str, dict[str, Any]] = {a: {} for a in agents}
    for item in settings:
        key, sep, value = item.partition("=")
        agent, dot, option = key.partition(".")
        if not sep or not dot or not option:
            raise ValueError(f"--set {item!r} must look like AGENT.KEY=VALUE")
        if agent not in out:
            raise ValueError(f"--set {item!r}: agent {agent!r} is not among the agents run ({', '.join(agents)})")
        try:
            out[agent][option] = json.loads(value)
        except ValueError:
            out[agent][option] = value
    return out


def main(
    agents: list[str],
    env_kwargs: dict[str, Any],
    *,
    episodes: int = 1,
    seed: int = 0,
    agent_configs: dict[str, dict[str, Any]] | None = None,
    out: Path | None = None,
    progress: bool = True,
) -> dict[str, dict[str, Any]]:
    """Run every agent for ``episodes`` episodes on one environment configuration.

    Returns agent name -> pooled summary (see :func:`placeenv.wrappers.summarise`), with
    ``steps_per_s`` added. With ``out``, writes ``summary.json`` (with the configuration),
    ``<agent>.csv`` per-step logs and ``pr_curves.png``.
    """
    import time

    import gymnasium as gym
    from tqdm import tqdm

    import placeenv  # noqa: F401  (registers the env)

    from ..agents import agent_class
    from ..agents.base import run_episode
    from ..wrappers import LocalisationScore

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}")
    if len(set(agents)) != len(agents):
        raise ValueError(f"agents {agents} are listed more than once")
    configs = agent_configs or {}
    made = {name: agent_class(name)(configs.get(name)) for name in agents}  # bad names/options fail here
    kwargs = dict(env_kwargs)
    if kwargs.get("obs_type", "auto") == "auto":
        kwargs["obs_type"] = "image" if any(a.requires_obs == "image" for a in made.values()) else "descriptor"
    for name, a in made.items():
        if a.requires_obs and a.requires_obs != kwargs["obs_type"]:
            raise ValueError(f"agent {name!r} needs obs_type={a.requires_obs!r}, not {kwargs['obs_type']!r}")

    results: dict[str, dict[str, Any]] = {}
    for name, agent in made.items():
        log = out / f"{name}.csv" if out is not None else None
        env = LocalisationScore(gym.make("PlaceMatch-v0", **kwargs), log_path=log)
        try:
            t0 = time.perf_counter()
            for e in tqdm(range(episodes), desc=f"run-agent {name}", unit="episode", disable=not progress or episodes == 1):
                run_episode(env, agent, seed=seed + e)
            dt = time.perf_counter() - t0
            results[name] = {**env.summary(), "steps_per_s": len(env.rows) / dt if dt > 0 else math.inf}
        finally:
            env.close()
    if out is not None:
        from scenes.dataset import write_json_atomic

        out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(
            out / "summary.json",
            {"env": {k: str(v) if isinstance(v, Path) else v for k, v in kwargs.items()}, "episodes": episodes,
             "seed": seed, "agents": {n: made[n].config for n in made}, "results": _json_safe(results)},
        )
        ds = kwargs.get("dataset")
        where = Path(ds["root"] if isinstance(ds, dict) else ds).name if ds else kwargs.get("scenario", "demo")
        first = next(iter(results.values()))
        tol, unit = first.get("tolerance", kwargs.get("tolerance_m", 10.0)), first.get("error_unit", "m")
        plot_pr_curves(results, out / "pr_curves.png", title=f"PlaceMatch-v0: {where}, tolerance {tol:g} {unit}")
    return results


def _json_safe(v: Any) -> Any:
    # JSON has no NaN/inf: undefined figures (e.g. precision with no answer) become null
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """The summaries as a text table: one row per figure, one column per agent."""
    names = list(results)
    units = {r.get("error_unit", "m") for r in results.values()}
    unit = units.pop() if len(units) == 1 else "m or frames"
    rows = [(key, label.format(unit=unit), fmt) for key, label, fmt in TABLE_ROWS]
    label_w = max(len(r[1]) for r in rows)
    col_w = max(10, *(len(n) for n in names))
    lines = [" " * label_w + "".join(f"  {n:>{col_w}}" for n in names)]
    for key, label, fmt in rows:
        cells = []
        for n in names:
            v = results[n].get(key)
            cells.append("-" if v is None or (isinstance(v, float) and math.isnan(v)) else fmt.format(v))
        lines.append(f"{label:<{label_w}}" + "".join(f"  {c:>{col_w}}" for c in cells))
    tol = {r.get("tolerance") for r in results.values()} - {None}
    if len(tol) == 1:
        lines.append(f"a match is correct within {tol.pop():g} {unit}; {METRIC_DEFINITIONS['p_at_100r']}")
    return "\n".join(lines)


def plot_pr_curves(results: dict[str, dict[str, Any]], path: Path, title: str = "PlaceMatch-v0") -> Path:
    """PR curves of the agents that gave confidences, one PNG (written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from aligner.atomic import save_figure

    fig, ax = plt.subplots(figsize=(5, 4), dpi=120)
    from aligner.plots.styles import method_style

    for name, r in results.items():
        pr = r.get("pr_curve")
        colour, style, width = method_style(name)  # the same look as in compare's figures
        if pr:
            ax.plot(pr["recall"], pr["precision"], label=f"{name} (AUC {r['auc']:.2f})", drawstyle="steps-post",
                    color=colour, linestyle=style, linewidth=width)
        elif not math.isnan(r.get("precision", math.nan)):
            ax.plot([r["recall"]], [r["precision"]], "o", color=colour, label=f"{name} (no confidence)")
    ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.01), ylim=(0, 1.02), title=title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, path, dpi=fig.dpi)


def run(args: argparse.Namespace) -> int:
    from ..agents import AGENTS

    agents = list(args.agents)
    if args.model is not None:
        if not args.model.is_file():
            raise ValueError(f"--model {args.model} does not exist")
        if "ppo" not in agents:
            agents.append("ppo")
    if not agents:
        raise ValueError("name at least one agent (or give --model PATH.zip)")
    bad = [a for a in agents if a not in AGENTS]
    if bad:
        raise ValueError(f"unknown agent(s) {bad}; agents: {', '.join(AGENTS)}")
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    if args.dataset is not None and not args.dataset.is_dir():
        raise ValueError(f"--dataset {args.dataset} is not a folder")
    if args.dataset is not None and args.size is not None:
        # a dataset's frames are on disk at their size: --size would be silently ignored
        raise ValueError(f"--size goes with a generated --scenario; the frames of --dataset {args.dataset} are "
                         "used at the size they were written")
    if args.dataset is not None and args.scenario_seed != 0:
        raise ValueError("--scenario-seed goes with --scenario, not with --dataset")
    env_kwargs: dict[str, Any] = {
        "obs_type": args.obs_type,
        # several episodes from frame 0 would replay one traversal N times
        "start": args.start or ("first" if args.episodes == 1 else "random"),
        "episode_length": args.episode_length,
        "tolerance_m": args.tolerance,
        "references": args.references,
        "test_run": args.test_run,
    }
    if args.truth is not None and args.dataset is None:
        raise ValueError("--truth goes with --dataset (a generated scenario has its own exact truth)")
    if args.truth is not None:
        from aligner.datasets import SYNCHRONISED

        if args.truth != SYNCHRONISED and not Path(args.truth).is_file():
            raise ValueError(f"--truth {args.truth} does not exist (a truth file, or '{SYNCHRONISED}')")
        # the env's real-runs form: the folder and the truth that judges it (placeenv.realdata)
        truth = args.truth if args.truth == SYNCHRONISED else str(Path(args.truth).absolute())
        env_kwargs["dataset"] = {"root": str(args.dataset.absolute()), "truth": truth}
    elif args.dataset is not None:
        env_kwargs["dataset"] = args.dataset
    else:
        env_kwargs.update(scenario=args.scenario or "demo", scenario_seed=args.scenario_seed, size=args.size)
    configs = parse_settings(args.settings, agents)
    if args.model is not None:
        configs["ppo"].setdefault("model", str(args.model))
    outputs = ("summary.json", "pr_curves.png", *(f"{a}.csv" for a in agents))
    if args.out is not None:
        # the output rules of align/compare, before any episode: only a folder placematch
        # wrote, or --force; a file of an output's name replaced only when proven its own
        placematch_io.check_output_folder(args.out, "--out", outputs, args.force)
    results = main(agents, env_kwargs, episodes=args.episodes, seed=args.seed, agent_configs=configs, out=args.out)
    if args.out is not None:
        out = Path(args.out)
        placematch_io.write_manifest(out, {n: placematch_io.file_record(out / n) for n in outputs if (out / n).is_file()})
    print(format_table(results))
    if args.out is not None:
        print(f"\nwrote {args.out / 'summary.json'}, per-step logs and {args.out / 'pr_curves.png'}")
    return 0
