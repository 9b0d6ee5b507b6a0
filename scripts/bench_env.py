"""Benchmark PlaceMatch-v0: steps per second on a cached scenario, side by side in one run.

Rows: a random agent (``action_space.sample()``) with descriptor and with image
observations, bare (through ``gym.make``'s wrappers) and under ``LocalisationScore``;
then the agents (nearest neighbour, max-flow, SeqSLAM); the max-flow graph search with the
whole-map product every step (before issue 16) and with the block search, side by side
(target >= 2,000 steps/s at window 10); the default velocity agent's window path
(every step), its online tracker as the Python loop over references (before) and as one
compiled call per step (the default), steps/s and map rows multiplied per step; the step that ends an episode under
``LocalisationScore(log_path=...)`` at episodes 1 and 30, the log rewritten (before) and
appended; then the discrete wrappers for
Stable-Baselines3 with random actions (``PlaceMatchDiscrete-v0``; ``PlaceMatchWindowed-v0``,
whose every step runs the max-flow proposer); then, when the [rl] extra is installed,
SB3 PPO training steps/s (``MlpPolicy``, one env, collection and updates) on both.
Targets: >= 5,000 steps/s with descriptors and >= 1,000 with images for the random agent.
The scenario is generated once into the cache if missing (that time is not measured);
descriptors are cached too.

    .venv/bin/python scripts/bench_env.py [--scenario demo [--size 320x240] | --dataset DIR] [--steps 5000]
    .venv/bin/python scripts/bench_env.py --velocity-only --agent-steps 2000   # the velocity agent's table alone
    .venv-rl/bin/python scripts/bench_env.py --ppo-steps 2048   # with the PPO rows (make setup-rl first)
"""
from __future__ import annotations

import os

# One env steps on one core: BLAS threads on these tiny products only add synchronisation
# (on a loaded 2-core machine a threaded 330x1728 mat-vec took 4 ms instead of 0.02 ms).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import gymnasium as gym

import placeenv  # noqa: F401  (registers PlaceMatch-v0)
from placeenv.agents import make_agent
from placeenv.wrappers import LocalisationScore, write_log_csv

TARGETS = {"descriptor": 5000.0, "image": 1000.0}
#: steps/s the max-flow agent's block search aims at (window 10, demo map)
MAXFLOW_TARGET = 2000.0
#: the graph search's settings timed before / after the block search (label, config)
MAXFLOW_GRAPH = (
    ("exact, default checks (every 10 steps)", {"formulation": "exact"}),
    ("exact, relocalise_every=50", {"formulation": "exact", "relocalise_every": 50}),
    ("paper eta 0.01, relocalise_every=50", {"formulation": "paper", "eta": 0.01, "relocalise_every": 50}),
)

#: the default velocity agent's paths timed side by side (key, label, config)
VELOCITY_PATHS = (
    ("window", "window path (online=False)", {"online": False}),
    ("loop", "online tracker, Python loop (before)", {"tracker": "loop"}),
    ("compiled", "online tracker, compiled step (default)", {}),
)


class RewritingScore(LocalisationScore):
    """The log as before issue 16: the whole file rewritten at every episode end."""

    def _write_log(self) -> None:
        if self.log_path is not None and self.rows:
            write_log_csv(self.log_path, self.rows)
            self._logged = len(self.rows)


def steps_per_second(env: gym.Env, policy: Callable[[Any, dict], Any], steps: int, on_reset: Callable[[dict], None]) -> float:
    """Steps/s over ``steps`` steps (episodes restarted as they end; resets are timed too)."""
    obs, info = env.reset(seed=0)
    on_reset(info)
    t0 = time.perf_counter()
    for _ in range(steps):
        obs, _, term, trunc, info = env.step(policy(obs, info))
        if term or trunc:
            obs, info = env.reset()
            on_reset(info)
    return steps / (time.perf_counter() - t0)


def episode_end_ms(env: gym.Env, episodes: int) -> list[float]:
    """Milliseconds of the step that ends each of ``episodes`` episodes (random actions)."""
    env.action_space.seed(0)
    out = []
    for e in range(episodes):
        env.reset(seed=e)
        while True:
            a = env.action_space.sample()
            t0 = time.perf_counter()
            *_, term, trunc, _ = env.step(a)
            if term or trunc:
                out.append(1e3 * (time.perf_counter() - t0))
                break
    return out


def velocity_table(source: dict[str, Any], agent_steps: int) -> None:
    """Time and print the default velocity agent's paths side by side (:data:`VELOCITY_PATHS`)."""
    # the default velocity agent: the window path every step, the online tracker as a Python
    # loop over references (before issue 16's item 5) and compiled (the default)
    velocity_rows: dict[str, float] = {}
    velocity_products: dict[str, float] = {}
    for order in (VELOCITY_PATHS, VELOCITY_PATHS[::-1]):  # each first once, best of two: the machine is shared
        for key, _, config in order:
            agent = make_agent("maxflow", config)
            done: list[int] = []

            def on_reset(i: dict, a: Any = agent, done: list[int] = done) -> None:
                done.append(a._tracker.products if hasattr(a, "_tracker") else 0)
                a.reset(i["map"], i)

            env = LocalisationScore(gym.make("PlaceMatch-v0", obs_type="descriptor", **source))
            v = steps_per_second(env, agent.act, agent_steps, on_reset)
            velocity_rows[key] = max(velocity_rows.get(key, 0.0), v)
            if hasattr(agent, "_tracker"):
                velocity_products[key] = (sum(done) + agent._tracker.products) / agent_steps
            env.close()
    probe = gym.make("PlaceMatch-v0", obs_type="descriptor", **source)
    map_rows = len(probe.unwrapped.map.stacked_descriptors())
    probe.close()
    print(f"\nvelocity agent (the default), window 10, {agent_steps} steps (best of 2), target {MAXFLOW_TARGET:.0f} steps/s")
    print(f"{'path':<44} {'steps/s':>10} {'x window':>9} {'x loop':>7} {'x target':>9} {'map rows/step':>14}")
    for key, label, _ in VELOCITY_PATHS:
        rows_per = velocity_products.get(key, 10.0 * map_rows)  # the window path: every frame against the whole map
        print(f"{label:<44} {velocity_rows[key]:>10.0f} {velocity_rows[key] / velocity_rows['window']:>8.1f}x "
              f"{velocity_rows[key] / velocity_rows['loop']:>6.2f}x {velocity_rows[key] / MAXFLOW_TARGET:>8.2f}x {rows_per:>14.0f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scenario", default="demo")
    src.add_argument("--dataset", type=Path, default=None)
    p.add_argument("--size", default=None, help="frame size WxH of the scenario (default: the preset's)")
    p.add_argument("--steps", type=int, default=5000, help="steps per random-agent row (default 5000)")
    p.add_argument("--agent-steps", type=int, default=300, help="steps per agent row (default 300)")
    p.add_argument("--log-episodes", type=int, default=30, help="episodes of the log rows (default 30)")
    p.add_argument("--velocity-only", action="store_true", help="only the velocity agent's table (the default agent's paths)")
    p.add_argument("--ppo-steps", type=int, default=1024, help="PPO training steps per row, needs the [rl] extra (default 1024)")
    args = p.parse_args()
    source: dict[str, Any] = {"dataset": args.dataset} if args.dataset else {"scenario": args.scenario, "size": args.size}
    if args.velocity_only:
        gym.make("PlaceMatch-v0", obs_type="descriptor", **source).close()  # generate / describe outside the clock
        return velocity_table(source, args.agent_steps)

    # make once outside the clock: generates the scenario and fills the descriptor cache
    t0 = time.perf_counter()
    gym.make("PlaceMatch-v0", obs_type="descriptor", **source).close()
    first_make = time.perf_counter() - t0
    t0 = time.perf_counter()
    probe = gym.make("PlaceMatch-v0", obs_type="image", **source)
    cached_make = time.perf_counter() - t0
    desc = probe.unwrapped.map
    print(f"scenario: {source}; map {desc}; test frames {probe.observation_space.shape}; "
          f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    print(f"first make (generate + describe if not cached): {first_make:.2f} s; make from cache (image obs): {cached_make:.2f} s")
    probe.close()

    rows: list[tuple[str, str, float, int]] = []
    for obs_type in ("descriptor", "image"):
        for scored in (False, True):
            env = gym.make("PlaceMatch-v0", obs_type=obs_type, **source)
            if scored:
                env = LocalisationScore(env)
            env.action_space.seed(0)
            sps = steps_per_second(env, lambda o, i, e=env: e.action_space.sample(), args.steps, lambda i: None)
            rows.append((f"random{' + LocalisationScore' if scored else ''}", obs_type, sps, args.steps))
            env.close()

    for name, obs_type in (("nearest", "descriptor"), ("maxflow", "descriptor"), ("seqslam", "image")):
        try:
            agent = make_agent(name)
        except ImportError as e:  # an agent whose aligner part is missing is reported, not fatal
            print(f"skipping {name}: {e}")
            continue
        env = LocalisationScore(gym.make("PlaceMatch-v0", obs_type=obs_type, **source))
        sps = steps_per_second(env, agent.act, args.agent_steps, lambda i, a=agent: a.reset(i["map"], i))
        rows.append((name, obs_type, sps, args.agent_steps))
        env.close()

    graph_rows = []
    for label, config in MAXFLOW_GRAPH:
        sps: dict[str, float] = {}
        products: dict[str, float] = {}  # map rows multiplied per step: what the block search saves, free of noise
        for order in (("map", "block"), ("block", "map")):  # each first once, best of two: the machine is shared
            for sims in order:
                agent = make_agent("maxflow", {**config, "similarities": sims})
                done: list[int] = []

                def on_reset(i: dict, a: Any = agent, done: list[int] = done) -> None:
                    done.append(a._sims.products if hasattr(a, "_sims") else 0)
                    a.reset(i["map"], i)

                env = LocalisationScore(gym.make("PlaceMatch-v0", obs_type="descriptor", **source))
                v = steps_per_second(env, agent.act, args.agent_steps, on_reset)
                sps[sims] = max(sps.get(sims, 0.0), v)
                products[sims] = (sum(done) + agent._sims.products) / args.agent_steps
                env.close()
        graph_rows.append((label, sps["map"], sps["block"], products["map"], products["block"]))


    log_rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, wrapper in (("rewritten (before)", RewritingScore), ("appended", LocalisationScore)):
            env = wrapper(gym.make("PlaceMatch-v0", obs_type="descriptor", **source), log_path=Path(tmp) / f"{wrapper.__name__}.csv")
            ends = episode_end_ms(env, args.log_episodes)
            log_rows.append((name, ends[0], ends[-1], len(env.rows)))
            env.close()

    for env_id in ("PlaceMatchDiscrete-v0", "PlaceMatchWindowed-v0"):
        env = gym.make(env_id, **source)
        env.action_space.seed(0)
        n = args.steps if env_id == "PlaceMatchDiscrete-v0" else args.agent_steps
        sps = steps_per_second(env, lambda o, i, e=env: e.action_space.sample(), n, lambda i: None)
        rows.append((f"random in {env_id}", "descriptor", sps, n))
        env.close()

    try:
        import torch
        from stable_baselines3 import PPO
    except ImportError as e:
        print(f"skipping the PPO rows (pip install -e '.[rl]'): {e}")
    else:
        torch.set_num_threads(1)
        for env_id in ("PlaceMatchDiscrete-v0", "PlaceMatchWindowed-v0"):
            env = gym.make(env_id, **source)
            model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=4, seed=0, device="cpu")
            t0 = time.perf_counter()
            model.learn(total_timesteps=args.ppo_steps)
            rows.append((f"PPO training in {env_id}", "descriptor", model.num_timesteps / (time.perf_counter() - t0), model.num_timesteps))
            env.close()

    print()
    print(f"{'agent':<44} {'observation':<11} {'steps':>6} {'steps/s':>10} {'target':>8} {'x target':>9}")
    for name, obs_type, sps, n in rows:
        target = TARGETS[obs_type] if name in ("random", "random + LocalisationScore") else None
        tcol = f"{target:>8.0f} {sps / target:>8.1f}x" if target else f"{'-':>8} {'-':>9}"
        print(f"{name:<44} {obs_type:<11} {n:>6} {sps:>10.0f} {tcol}")
    d = {r[1]: r[2] for r in rows if r[0] == "random"}
    print(f"\nimage / descriptor steps/s ratio (random agent): {d['image'] / d['descriptor']:.2f}")

    print(f"\nmax-flow graph search, window 10, {args.agent_steps} steps (best of 2), target {MAXFLOW_TARGET:.0f} steps/s")
    print(f"{'settings':<40} {'whole map':>10} {'block':>10} {'after/before':>13} {'x target':>9} {'map rows/step: whole':>21} {'block':>6}")
    for label, before, after, rows_before, rows_after in graph_rows:
        print(f"{label:<40} {before:>10.0f} {after:>10.0f} {after / before:>12.2f}x {after / MAXFLOW_TARGET:>8.2f}x "
              f"{rows_before:>21.0f} {rows_after:>6.0f}")
    velocity_table(source, args.agent_steps)
    print(f"\nLocalisationScore(log_path=...), random agent: the step that ends an episode (ms)")
    print(f"{'log':<20} {'episode 1':>10} {f'episode {args.log_episodes}':>11} {'rows logged':>12}")
    for name, first, last, n in log_rows:
        print(f"{name:<20} {first:>10.2f} {last:>11.2f} {n:>12}")


if __name__ == "__main__":
    main()
