#!/usr/bin/env python3
"""The option learner's start-up: from its construction to its first batch received (issue 19).

  python benchmarks/learner_startup.py [--capacities 1e5 1e6 1e7] [--before-upto 1e6]

For each replay capacity: an ``OptionLearner`` built as a run builds it (grid-gprime, the
shapes in its run context), then the time until one waiting rollout batch is in its buffer, and how
much its resident memory grew. For comparison, the time the ring of before took to allocate
(every column written with ``np.full``), up to ``--before-upto`` (it commits all that memory).
The last column is ``workers.option_learner.replay_bytes``: what the ring holds when full, the
figure the supervisor checks against the memory available before a run starts.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.multiprocessing as mp  # noqa: E402

from a3c_ptf.config import Config  # noqa: E402
from a3c_ptf.networks import Actor, Critic, build_option_network  # noqa: E402
from a3c_ptf.shared import ParameterStore, SharedAdam  # noqa: E402
from workers.channels import LaneQueue  # noqa: E402
from workers.common import RunContext, SharedCounters, make_env  # noqa: E402
from workers.option_learner import OptionLearner, _replay_columns, replay_bytes  # noqa: E402

N_OPTIONS = 3


def rss_bytes() -> int:
    return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def context(capacity: int, obs_dim: int) -> RunContext:
    spawn = mp.get_context("spawn")
    config = Config(algo="ptf-a3c", task="grid-gprime", replay_capacity=capacity)
    actor, critic = Actor(obs_dim, gym.spaces.Discrete(4)), Critic(obs_dim)
    net = build_option_network(config, obs_dim, N_OPTIONS)
    return RunContext(config, actor, critic, SharedAdam(list(actor.parameters())),
                      SharedCounters(spawn), metrics=LaneQueue(["MainProcess"]), stop=None,
                      obs_dim=obs_dim, action_shape=(), discrete=True, n_options=N_OPTIONS,
                      option_store=ParameterStore(net),
                      transitions=LaneQueue(["MainProcess"], 1 << 20))


def batch(obs_dim: int, t: int = 32):
    rng = np.random.default_rng(0)
    return (rng.random((t, obs_dim), dtype=np.float32), rng.integers(0, 4, t),
            rng.random(t, dtype=np.float32), rng.random((t, obs_dim), dtype=np.float32),
            np.zeros(t, np.float32), rng.integers(0, N_OPTIONS, t),
            np.ones((t, N_OPTIONS), np.float32))


def startup_s(capacity: int, obs_dim: int) -> tuple[float, int]:
    """Seconds from construction to the first batch in the buffer; the RSS it added."""
    ctx = context(capacity, obs_dim)
    ctx.transitions.put_nowait(batch(obs_dim))
    rss = rss_bytes()
    started = time.perf_counter()
    learner = OptionLearner(ctx)
    assert learner.drain() == 1 and learner.buffer.size == 32
    took = time.perf_counter() - started
    return took, rss_bytes() - rss


def before_s(capacity: int, obs_dim: int) -> float:
    """The np.full ring of before: its allocation alone."""
    started = time.perf_counter()
    cols = [np.full(shape, 0, dtype) for shape, dtype in
            _replay_columns(capacity, obs_dim, (), N_OPTIONS, np.int64).values()]
    took = time.perf_counter() - started
    del cols
    return took


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--capacities", nargs="+", type=float, default=[1e5, 1e6, 1e7])
    p.add_argument("--before-upto", type=float, default=1e6)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    torch.set_num_threads(1)
    env = make_env(Config(task="grid-gprime"))
    obs_dim = int(np.prod(env.observation_space.shape))
    env.close()
    print(f"load average {open('/proc/loadavg').read().split()[:3]}; grid-gprime, "
          f"obs dim {obs_dim}, {N_OPTIONS} options; median of {args.repeats}")
    print(f"{'capacity':>12} {'to first batch':>15} {'RSS added':>10} {'np.full before':>15} "
          f"{'full ring':>10}")
    for cap in map(int, args.capacities):
        runs = [startup_s(cap, obs_dim) for _ in range(args.repeats)]
        took = statistics.median(t for t, _ in runs)
        added = statistics.median(r for _, r in runs)
        before = (f"{statistics.median(before_s(cap, obs_dim) for _ in range(args.repeats)):.3f} s"
                  if cap <= args.before_upto else "—")
        print(f"{cap:>12,} {took:>13.3f} s {added / 2**20:>7.0f} MB {before:>15} "
              f"{replay_bytes(cap, obs_dim, (), N_OPTIONS, np.int64) / 2**30:>6.2f} GiB")


if __name__ == "__main__":
    main()
