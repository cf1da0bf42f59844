#!/usr/bin/env python3
"""The option learner's arithmetic on one core: option-value updates/s, termination steps/s, sampling.

  python benchmarks/option_learner.py [--tasks grid-gprime pinball-gprime] [--updates 20000]

For each task an ``OptionLearner`` is built as a run builds it (``workers/option_learner.py``:
the option network of the run's config, its target copy, ``OptionSteps`` with the run's Adam, the
replay ring), with the task's observation size and one option per shipped source, and its
replay filled with ``--fill`` random transitions. Then, one process, one torch thread:

- ``value_step``: one option-value update of Alg. 2 on a minibatch of ``option_batch`` (32),
  the minibatch drawn beforehand, so this is the arithmetic alone: the learner's step (compiled,
  ``a3c_ptf/option_kernel.py``, where the network is the paper's), and numpy's
  (``a3c_ptf/option_steps.py``, what ``--option-kernel numpy`` runs) beside it;
- ``sample + value_step``: the learner's step with its draw from the replay, as ``update_values``
  makes it: the learner's rate;
- ``ReplayBuffer.sample``: the draw alone;
- ``termination_step``: one Eq. (5) step on a rollout batch of ``t_max`` (32) transitions, and
  on one transition;
- ``update_termination (transition)``: a rollout batch's Eq. (5) steps under
  ``--termination-updates transition``, one per transition, as the learner makes them; the
  figure is per transition.

Each line gives updates/s and µs per update in this process's CPU time (what one core spends
on them, whatever else runs on the machine), and the wall time beside it, each the best of
``--repeats`` timings. The load average is printed before and after: compare figures from one
sitting only.
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402
import torch.multiprocessing as mp  # noqa: E402

from a3c_ptf.config import Config  # noqa: E402
from a3c_ptf.networks import Actor, Critic, build_option_network  # noqa: E402
from a3c_ptf.shared import ParameterStore, SharedAdam  # noqa: E402
from a3c_ptf.sources import default_source_paths  # noqa: E402
from envs.tasks import TASKS  # noqa: E402
from workers.channels import LaneQueue  # noqa: E402
from workers.common import RunContext, SharedCounters, make_env  # noqa: E402
from workers.option_learner import OptionLearner, learner_process_setup  # noqa: E402


def load() -> str:
    return " ".join(open("/proc/loadavg").read().split()[:3])


def learner_for(task: str, fill: int, seed: int = 0, **overrides) -> OptionLearner:
    """An OptionLearner as ``run_option_learner`` builds it, its replay holding ``fill``
    random transitions (the network's numbers do not change its cost)."""
    config = Config(algo="ptf-a3c", task=task, **overrides)
    env = make_env(config)
    obs_dim = int(np.prod(env.observation_space.shape))
    action_space = env.action_space
    env.close()
    discrete = isinstance(action_space, gym.spaces.Discrete)
    n_options = len(default_source_paths(TASKS[task].domain))
    spawn = mp.get_context("spawn")
    actor, critic = Actor(obs_dim, action_space), Critic(obs_dim)
    ctx = RunContext(config, actor, critic, SharedAdam(list(actor.parameters())),
                     SharedCounters(spawn), metrics=LaneQueue(["MainProcess"]), stop=None,
                     obs_dim=obs_dim, action_shape=tuple(action_space.shape), discrete=discrete,
                     n_options=n_options,
                     option_store=ParameterStore(build_option_network(config, obs_dim, n_options)),
                     transitions=LaneQueue(["MainProcess"], 1 << 20))
    learner = OptionLearner(ctx)
    rng = np.random.default_rng(seed)
    for _ in range(0, fill, 1000):
        learner.buffer.add(*transitions(rng, 1000, obs_dim, action_space, n_options))
    return learner


def transitions(rng, n: int, obs_dim: int, action_space, n_options: int) -> tuple:
    """``n`` random ``(s, a, r, s′, terminated, o, m)`` as a worker's message lays them out."""
    if isinstance(action_space, gym.spaces.Discrete):
        actions = rng.integers(0, action_space.n, n)
    else:
        actions = rng.uniform(-1, 1, (n, *action_space.shape)).astype(np.float32)
    return (rng.random((n, obs_dim), dtype=np.float32), actions, rng.random(n, dtype=np.float32),
            rng.random((n, obs_dim), dtype=np.float32),
            (rng.random(n) < 0.01).astype(np.float32), rng.integers(0, n_options, n),
            (rng.random((n, n_options)) < 0.7).astype(np.float32))


def best_per_call(fn, calls: int, repeats: int) -> tuple[float, float]:
    """(CPU, wall) seconds per call of ``fn()``, each the best of ``repeats`` timings of
    ``calls`` calls. CPU time is this process's own: on a shared machine it counts the cycles
    the learner needs, whoever else runs; wall time counts the waits too."""
    fn()  # buffers allocated, caches warm
    cpu = wall = float("inf")
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(calls):
            fn()
        cpu = min(cpu, (time.process_time() - c0) / calls)
        wall = min(wall, (time.perf_counter() - t0) / calls)
    return cpu, wall


def measure(task: str, updates: int, repeats: int, fill: int) -> list[tuple[str, tuple]]:
    """(what, (CPU, wall) seconds per update) for each measured thing of ``task``."""
    learner = learner_for(task, fill)  # its compiled step loaded (from numba's cache) already
    cfg, steps, buffer, rng = learner.cfg, learner.steps, learner.buffer, learner.rng
    batch = buffer.sample(cfg.option_batch, rng)
    xi = cfg.xi_value

    learners_step = learner.compiled or steps.value_step
    kind = "compiled" if learner.compiled else "numpy"

    def value_step(b=batch, step=learners_step):
        step(b["obs"], b["rewards"], b["next_obs"], b["terminated"], b["masks"], cfg.gamma,
             cfg.double_max)

    def sample_and_value_step():
        value_step(buffer.sample(cfg.option_batch, rng))

    rollout = buffer.sample(cfg.t_max, rng)
    rollout["terminated"][:] = 0.0  # every transition takes its Eq. (5) step
    options = rng.integers(0, learner.ctx.n_options, cfg.t_max)
    per_transition = dataclasses.replace(cfg, termination_updates="transition")
    learner_t = learner_for(task, 0)
    learner_t.cfg = per_transition
    n, t = cfg.option_batch, cfg.t_max
    things = [  # (what, the call, calls per timing, updates per call)
        (f"value_step (batch {n}), {kind}", value_step, updates, 1),
        ("sample + value_step", sample_and_value_step, updates, 1),
        (f"value_step (batch {n}), numpy", lambda: value_step(step=steps.value_step), updates, 1),
        (f"ReplayBuffer.sample ({n})", lambda: buffer.sample(n, rng), updates, 1),
        (f"termination_step (batch {t})",
         lambda: steps.termination_step(rollout["next_obs"], options, xi), updates, 1),
        ("termination_step (1 transition)",
         lambda: steps.termination_step(rollout["next_obs"][:1], options[:1], xi), updates, 1),
        ("update_termination (transition), per transition",
         lambda: learner_t.update_termination(rollout["next_obs"], rollout["terminated"], options),
         max(1, updates // t), t),
    ]
    return [(what, tuple(x / per for x in best_per_call(fn, calls, repeats)))
            for what, fn, calls, per in things]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["grid-gprime", "pinball-gprime"],
                   help="tasks whose observation size and shipped sources size the network")
    p.add_argument("--updates", type=int, default=20_000,
                   help="calls per timing (the per-transition termination: this many transitions)")
    p.add_argument("--repeats", type=int, default=3, help="timings per thing; the best is printed")
    p.add_argument("--fill", type=int, default=100_000,
                   help="random transitions in the replay before the timings")
    ns = p.parse_args()
    learner_process_setup()  # as run_option_learner: one torch thread, denormals flushed
    print(f"load average {load()} (start); one process, the learner's CPU settings, "
          f"best of {ns.repeats}",
          flush=True)
    for task in ns.tasks:
        for what, (cpu, wall) in measure(task, ns.updates, ns.repeats, ns.fill):
            print(f"{task:15s} {what:48s} {1 / cpu:>10,.0f} updates/s {cpu * 1e6:>8.1f} µs/update"
                  f"   (wall {wall * 1e6:.1f} µs)", flush=True)
    print(f"load average {load()} (end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
