"""SB3 PPO training steps/s on the SB3-ready ids, with and without the compact observation.

Side by side in one run: ``model.learn`` (``MlpPolicy``, CPU, one env) on
``PlaceMatchDiscrete-v0`` and ``PlaceMatchWindowed-v0``, descriptor observations as they
are (6,912 floats for HOG on the demo) and through ``compact_obs=DIM``
(:class:`placeenv.wrappers.CompactObservation`), with SB3's default PPO settings
(``n_steps=2048, batch_size=64, n_epochs=10``) and with the recommended ones
(:data:`RECOMMENDED_PPO`). Each row splits the wall time into the env's own steps (a
timing wrapper around the env), the rest of the rollouts (the policy's forward passes
and SB3's per-step bookkeeping) and the updates (``train()``, with learn()'s setup), so a rate below the target says
which side is slow. The target is issue 26's: >= 500 steps/s on 2 cores.

Not part of ``make test`` (it needs the [rl] extra); without stable-baselines3 it says so
and exits 0.

    make setup-rl TORCH='torch==2.13.0'
    .venv-rl/bin/python scripts/bench_sb3.py [--scenario demo] [--steps 8192] [--dim 64] [--threads 1]
"""
from __future__ import annotations

import os

# one env steps on one core: BLAS threads on these small products only add synchronisation
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from typing import Any  # noqa: E402

#: the issue's target (SB3 training steps/s on 2 cores)
TARGET = 500.0
#: SB3 PPO's own defaults (written out, so the table says what was run)
SB3_DEFAULT_PPO: dict[str, Any] = {"n_steps": 2048, "batch_size": 64, "n_epochs": 10}
#: the recommended setting for this env (docs/RESULTS.md): larger minibatches and fewer
#: epochs make an update ~8x fewer gradient steps per collected step (n_epochs *
#: n_steps / batch_size = 10 per 512 steps against 320 per 2048) at the same data
RECOMMENDED_PPO: dict[str, Any] = {"n_steps": 512, "batch_size": 256, "n_epochs": 5}


def bench(env_id: str, steps: int, ppo: dict[str, Any], net_arch: list[int], **env_kwargs: Any) -> dict[str, Any]:
    """PPO ``learn`` steps/s on ``gym.make(env_id, **env_kwargs)`` and where the time went."""
    import gymnasium as gym
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    class Timed(gym.Wrapper):
        """Adds up the wall time inside the env's step and reset while a rollout runs (the
        reset learn() makes before the first one belongs to its setup, not to a rollout)."""

        seconds = 0.0
        on = False

        def step(self, action: Any) -> Any:
            t0 = time.perf_counter()
            out = self.env.step(action)
            Timed.seconds += (time.perf_counter() - t0) * Timed.on
            return out

        def reset(self, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            out = self.env.reset(**kwargs)
            Timed.seconds += (time.perf_counter() - t0) * Timed.on
            return out

    class Phases(BaseCallback):
        """Wall time of the rollouts (env + forward passes); the rest of learn() is updates."""

        def __init__(self) -> None:
            super().__init__()
            self.rollout = 0.0

        def _on_rollout_start(self) -> None:
            Timed.on = True
            self._t0 = time.perf_counter()

        def _on_rollout_end(self) -> None:
            self.rollout += time.perf_counter() - self._t0
            Timed.on = False

        def _on_step(self) -> bool:
            return True

    env = Timed(gym.make(env_id, **env_kwargs))
    # warm up outside the clock: the first steps in a process compile max-flow's kernels (numba)
    env.action_space.seed(0)
    env.reset(seed=0)
    for _ in range(20):
        env.step(env.action_space.sample())
    model = PPO("MlpPolicy", env, seed=0, device="cpu", verbose=0, policy_kwargs={"net_arch": net_arch}, **ppo)
    # rounded up to whole rollouts: PPO stops at the first multiple of n_steps
    total = -(-steps // ppo["n_steps"]) * ppo["n_steps"]
    Timed.seconds = 0.0
    phases = Phases()
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, callback=phases)
    wall = time.perf_counter() - t0
    env.close()
    n = model.num_timesteps
    return {"env_id": env_id, "obs_dim": int(env.observation_space.shape[0]), "actions": int(env.action_space.n),
            "steps": n, "steps_per_s": n / wall, "env_s": Timed.seconds, "forward_s": phases.rollout - Timed.seconds,
            "update_s": wall - phases.rollout, "wall_s": wall}  # update_s: train() and learn()'s setup


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="demo")
    p.add_argument("--steps", type=int, default=8192, help="PPO steps per discrete row (default 8192)")
    p.add_argument("--windowed-steps", type=int, default=2048,
                   help="PPO steps per windowed row: every env step runs max-flow (default 2048)")
    p.add_argument("--dim", type=int, default=64, help="compact_obs dimensions (default 64)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (default 1: the env steps on the other core; with 2 the policy's small "
                        "products contend with it)")
    p.add_argument("--net-arch", type=int, nargs="+", default=[64, 64], help="MlpPolicy hidden layers (default SB3's 64 64)")
    p.add_argument("--no-windowed", action="store_true", help="skip the PlaceMatchWindowed-v0 rows")
    args = p.parse_args(argv)
    if importlib.util.find_spec("stable_baselines3") is None or importlib.util.find_spec("torch") is None:
        print("bench_sb3: skipped: stable-baselines3 / torch are not installed (the [rl] extra: "
              "`make setup-rl`, then run this with .venv-rl/bin/python)", file=sys.stderr)
        return 0
    import gymnasium as gym
    import torch

    import placeenv

    torch.set_num_threads(args.threads)
    base = {"scenario": args.scenario, "progress": False}
    gym.make(placeenv.DISCRETE_ENV_ID, **base).close()  # generate / describe the scenario outside the clock
    ids = [(placeenv.DISCRETE_ENV_ID, args.steps)]
    if not args.no_windowed:
        ids.append((placeenv.WINDOWED_ENV_ID, args.windowed_steps))
    rows = []
    for env_id, steps in ids:
        for ppo_label, ppo in (("SB3 default", SB3_DEFAULT_PPO), ("recommended", RECOMMENDED_PPO)):
            for obs_label, extra in (("as is", {}), (f"compact_obs={args.dim}", {"compact_obs": args.dim})):
                r = bench(env_id, steps, ppo, args.net_arch, **base, **extra)
                rows.append({"ppo": ppo_label, "obs": obs_label, **r})
                print(f"  {env_id} {obs_label} {ppo_label}: {r['steps_per_s']:.0f} steps/s", file=sys.stderr, flush=True)
    print(f"PPO MlpPolicy {args.net_arch}, CPU, torch threads {torch.get_num_threads()}, {os.cpu_count()} cores, "
          f"torch {torch.__version__}; load average {os.getloadavg()[0]:.1f}")
    print(f"SB3 default: {SB3_DEFAULT_PPO}; recommended: {RECOMMENDED_PPO}")
    print()
    print("| id | observation | obs dim | PPO setting | steps | steps/s | x target (500) | env s | policy + SB3 in rollouts s | update s |")
    print("|---|---|---:|---|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        print(f"| {r['env_id']} | {r['obs']} | {r['obs_dim']} | {r['ppo']} | {r['steps']} | {r['steps_per_s']:,.0f} | "
              f"{r['steps_per_s'] / TARGET:.2f} | {r['env_s']:.1f} | {r['forward_s']:.1f} | {r['update_s']:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
