"""Steps per second of the SB3-ready ids with and without the compact observation wrapper.

A random policy (``action_space.sample()``, seeded) plays ``PlaceMatchDiscrete-v0`` and
``PlaceMatchWindowed-v0`` through ``gym.make`` (its checker and time-limit wrappers
included), with descriptor observations as they are (``D`` floats: 6,912 for HOG on the
demo) and with :class:`placeenv.wrappers.CompactObservation` (``compact_obs=DIM``, a
seeded random projection or the map's PCA). This is the environment's side of a
training step; the policy's side (SB3/torch) is not installed with ``make test`` and is
not timed here (``scripts/bench_sb3.py`` times PPO itself, .venv-rl): the wrapper's point is that its first layer reads ``DIM`` numbers, not
``D``. Episodes reset automatically; the scenario is generated into the cache if missing
(not timed).

    .venv/bin/python scripts/bench_compact_obs.py [--scenario demo] [--steps 3000] [--dim 64]
"""
from __future__ import annotations

import os

# one env steps on one core: BLAS threads on these small products only add synchronisation
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402

import placeenv  # noqa: E402, F401  (registers the ids)


def steps_per_s(env_id: str, steps: int, **kwargs: Any) -> tuple[float, tuple[int, ...]]:
    """Random-policy steps/s of ``gym.make(env_id, **kwargs)`` and its observation shape."""
    env = gym.make(env_id, **kwargs)
    env.action_space.seed(0)
    env.reset(seed=0)
    n = 0
    t0 = time.perf_counter()
    while n < steps:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        n += 1
        if terminated or truncated:
            env.reset()
    dt = time.perf_counter() - t0
    shape = env.observation_space.shape
    env.close()
    return n / dt, shape


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="demo")
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--windowed-steps", type=int, default=1000, help="the windowed id runs max-flow every step")
    p.add_argument("--dim", type=int, default=64)
    args = p.parse_args()
    base = {"scenario": args.scenario, "progress": False}
    rows = []
    for env_id, steps in ((placeenv.DISCRETE_ENV_ID, args.steps), (placeenv.WINDOWED_ENV_ID, args.windowed_steps)):
        for label, extra in (("as is", {}), (f"compact_obs={args.dim} (random)", {"compact_obs": args.dim}),
                             (f"compact_obs={args.dim} (pca)", {"compact_obs": args.dim, "compact_method": "pca"})):
            rate, shape = steps_per_s(env_id, steps, **base, **extra)
            rows.append((env_id, label, shape[0], rate))
    print(f"| id | observation | obs dim | steps/s (random policy, {os.cpu_count()} cores) |")
    print("|---|---|---:|---:|")
    for env_id, label, dim, rate in rows:
        print(f"| {env_id} | {label} | {dim} | {rate:,.0f} |")


if __name__ == "__main__":
    main()
