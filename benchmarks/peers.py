#!/usr/bin/env python3
"""This project's A3C, PPO and PTF-A3C beside Stable-Baselines3's PPO and A2C, on grid-gprime.

  pip install -r requirements-bench.txt
  python benchmarks/peers.py [--budget 300000] [--seeds 1 2 3] [--workers 2]

Every method trains on the same env (grid W, goal g′, the paper's reward) with the same network
size (two hidden layers of 64, relu) and is read the same way: a progress row every
budget/200 env steps with the mean discounted return Σγᵗr (γ = 0.99) of the episodes that ended
in it, the curve resampled onto 201 points and smoothed as in docs/RESULTS.md, and the first
env step where it reaches 3.825 (90 % of the optimum 4.25). Printed per method: env steps/s
after warm-up, env steps to 3.825 and wall seconds to 3.825 (means over the seeds that reach
it, with how many did), and the machine's load average while it ran.

Stable-Baselines3 is an optional dependency (requirements-bench.txt); without it the SB3 rows
are skipped with a note.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from a3c_ptf.config import Config  # noqa: E402
from experiments.stats import (GRID_POINTS, first_step_at, read_progress,  # noqa: E402
                               resample, sps_after_warmup, step_grid, wall_at_step)

TASK = "grid-gprime"
GAMMA = 0.99
THRESHOLD = 3.825  # 90 % of the optimum on W (docs/RESULTS.md)
OURS = {"A3C": "a3c", "PPO": "ppo", "PTF-A3C": "ptf-a3c"}


def read_run(path: Path) -> dict:
    """Steps/s, steps to the threshold and wall seconds to it, from a progress.csv."""
    progress = read_progress(path)
    x, y = progress["env_steps"], progress["discounted_return"]
    ok = np.isfinite(x) & np.isfinite(y)
    budget = float(x[-1])
    grid = step_grid(budget)
    steps = first_step_at(grid, resample(x[ok], y[ok], grid), THRESHOLD)
    return {"sps": sps_after_warmup(progress), "steps": steps,
            "wall": math.nan if steps is None else wall_at_step(progress, steps)}


def run_ours(algo: str, budget: int, seed: int, workers: int) -> dict:
    from workers.supervisor import train

    with tempfile.TemporaryDirectory() as d:
        cfg = Config(algo=algo, task=TASK, workers=workers, total_steps=budget, logdir=d,
                     run_name="peer", seed=seed, checkpoint_every=1e9,
                     log_every_steps=budget // GRID_POINTS)
        if train(cfg, quiet=True) != 0:
            raise SystemExit(f"{algo} seed {seed} failed")
        return read_run(Path(d) / "peer" / "progress.csv")


def run_sb3(name: str, budget: int, seed: int) -> dict:
    """SB3's PPO (8 envs, its defaults) or A2C (its defaults), 2 × 64 relu, logged like ours."""
    import torch
    from stable_baselines3 import A2C, PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    import envs  # noqa: F401
    from envs.tasks import make_task

    every = budget // GRID_POINTS
    rows: list[tuple[int, float, float]] = []  # (env steps, wall s, mean disc. return)

    class Rows(BaseCallback):
        def _on_training_start(self) -> None:
            self.t0, self.ended, self.next_row = time.perf_counter(), [], every
            self.disc = np.zeros(self.training_env.num_envs)
            self.discount = np.ones(self.training_env.num_envs)

        def _on_step(self) -> bool:
            self.disc += self.discount * self.locals["rewards"]
            self.discount *= GAMMA
            for i in np.nonzero(self.locals["dones"])[0]:
                self.ended.append(self.disc[i])
                self.disc[i], self.discount[i] = 0.0, 1.0
            if self.num_timesteps >= self.next_row:
                mean = float(np.mean(self.ended)) if self.ended else math.nan
                rows.append((self.num_timesteps, time.perf_counter() - self.t0, mean))
                self.ended, self.next_row = [], self.next_row + every
            return True

    torch.set_num_threads(1)
    n_envs = 8 if name == "SB3 PPO" else 1
    env = make_vec_env(lambda: make_task(TASK), n_envs=n_envs, seed=seed)
    kwargs = dict(policy_kwargs=dict(net_arch=[64, 64], activation_fn=torch.nn.ReLU),
                  gamma=GAMMA, seed=seed, device="cpu", verbose=0)
    model = (PPO if name == "SB3 PPO" else A2C)("MlpPolicy", env, **kwargs)
    model.learn(total_timesteps=budget, callback=Rows())
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "progress.csv"
        path.write_text("env_steps,wall_s,discounted_return\n"
                        + "".join(f"{s},{w:.3f},{r}\n" for s, w, r in rows))
        return read_run(path)


def summary(runs: list[dict]) -> str:
    sps = np.nanmean([r["sps"] for r in runs])
    hit = [r for r in runs if r["steps"] is not None]
    if not hit:
        return f"{sps:>9,.0f} steps/s   not reached in any of {len(runs)} seeds"
    steps = np.mean([r["steps"] for r in hit])
    wall = np.mean([r["wall"] for r in hit])
    return (f"{sps:>9,.0f} steps/s   {steps:>9,.0f} steps to {THRESHOLD}   "
            f"{wall:>6.1f} s to {THRESHOLD}   ({len(hit)} of {len(runs)} seeds)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--budget", type=int, default=300_000, help="env steps per run")
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    p.add_argument("--workers", type=int, default=2, help="workers of this project's methods")
    p.add_argument("--methods", nargs="+", default=[*OURS, "SB3 PPO", "SB3 A2C"],
                   choices=[*OURS, "SB3 PPO", "SB3 A2C"])
    ns = p.parse_args()
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print("stable-baselines3 is not installed (pip install -r requirements-bench.txt): "
              "the SB3 rows are skipped", flush=True)
        ns.methods = [m for m in ns.methods if m in OURS]
    print(f"{TASK}, {ns.budget:,} env steps per run, seeds {ns.seeds}, this project's methods "
          f"with {ns.workers} workers; load average {os.getloadavg()[0]:.2f}", flush=True)
    for method in ns.methods:
        runs = [run_ours(OURS[method], ns.budget, s, ns.workers) if method in OURS
                else run_sb3(method, ns.budget, s) for s in ns.seeds]
        print(f"{method:8s} {summary(runs)}   load {os.getloadavg()[0]:.2f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
