#!/usr/bin/env python3
"""Steps per second of each env in one process with random actions (issue 2's targets).

  python benchmarks/env_speed.py [--steps 200000]

Targets on the 2-core dev machine: grid ≥ 100,000 steps/s, pinball ≥ 20,000, and the reacher
through our wrapper within 15 % of raw dm_control stepping (suite.load('reacher', 'easy')).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

import envs  # noqa: E402,F401


def gym_speed(env_id: str, steps: int, **kwargs) -> float:
    """Random actions (drawn up front, so the figure is the env's) through gym.make's wrappers."""
    env = gym.make(env_id, **kwargs)
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(min(steps, 10_000))]
    t0 = time.perf_counter()
    for i in range(steps):
        _, _, term, trunc, _ = env.step(actions[i % len(actions)])
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t0)


def dm_control_speed(steps: int) -> float:
    from dm_control import suite

    env = suite.load("reacher", "easy", task_kwargs={"random": 0})
    env.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (min(steps, 10_000), 2))
    t0 = time.perf_counter()
    for i in range(steps):
        if env.step(actions[i % len(actions)]).last():
            env.reset()
    return steps / (time.perf_counter() - t0)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=200_000)
    n = p.parse_args().steps
    grid = gym_speed("ptf/GridWorld-v0", n)
    print(f"grid     ptf/GridWorld-v0   {grid:>10,.0f} steps/s   (target ≥ 100,000)", flush=True)
    pinball = gym_speed("ptf/Pinball-v0", n // 2)
    print(f"pinball  ptf/Pinball-v0     {pinball:>10,.0f} steps/s   (target ≥ 20,000)", flush=True)
    ours = gym_speed("ptf/Reacher-v0", n // 10)
    raw = dm_control_speed(n // 10)
    print(f"reacher  ptf/Reacher-v0     {ours:>10,.0f} steps/s   raw dm_control {raw:,.0f} steps/s"
          f"   ratio {ours / raw:.2f} (target ≥ 0.85)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
