#!/usr/bin/env python3
"""Where a worker's time goes: cProfile of the A3C and the PTF-A3C worker on one task.

  python benchmarks/worker_profile.py [--task grid-gprime] [--steps 30000] [--top 25]

Each algorithm's worker is built as ``--serial`` builds it (workers/serial.py: the run
context, the worker class, its seams), and its ``rollout_and_update`` (Alg. 1: the rollout, the
returns, the loss, the Hogwild step, for PTF the options, the sources, the transfer term and
the push to the learner) runs under cProfile until ``--steps`` env steps. Between rollouts,
outside the profile, PTF's option learner takes what was pushed (as in a run, where it is
another process), so option learning starts after ``learning_starts`` and the workers pull
its network as they would. Printed per algorithm: env steps/s inside the profile (cProfile
slows Python calls, so it is below a run's), then the top entries by own time, in ms per 1000
env steps, and a few cumulative ones that group a worker's phases.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from a3c_ptf.config import Config  # noqa: E402
from a3c_ptf.contract import Counter  # noqa: E402
from workers.serial import SerialRun  # noqa: E402

#: Cumulative entries that show a worker's phases, as (file, function): those the profile has.
PHASES = {("a3c_worker.py", "rollout_and_update"), ("policy_worker.py", "step_with_policy"),
          ("call_and_return.py", "play_rollout"), ("call_and_return.py", "__call__"),
          ("call_and_return.py", "refresh"), ("policy_worker.py", "transfer_term"),
          ("policy_worker.py", "add_to"), ("policy_worker.py", "apply_update"),
          ("policy_worker.py", "push_transitions"), ("call_and_return.py", "applicability_mask"),
          ("seams.py", "push_gradients"), ("seams.py", "pull_parameters"),
          ("seams.py", "push_transitions"), ("_tensor.py", "backward"),
          ("policy_worker.py", "clip_gradients"), ("transfer.py", "transfer_gradients"),
          ("transfer.py", "transfer_surrogate")}


def profile_worker(algo: str, task: str, steps: int, seed: int = 1):
    """(env steps, seconds, pstats.Stats) of ``steps`` env steps of one worker."""
    with tempfile.TemporaryDirectory() as d:
        cfg = Config(algo=algo, task=task, workers=1, total_steps=10 ** 9, logdir=d,
                     run_name="profile", seed=seed, serial=True, checkpoint_every=1e9)
        run = SerialRun(cfg, quiet=True)
        run.start_children()
        worker, learner = run.worker, run.learner
        prof = cProfile.Profile()
        counters = run.ctx.counters
        spent = 0.0
        while counters.get(Counter.ENV_STEPS) < steps:
            t0 = time.perf_counter()
            prof.enable()
            worker.rollout_and_update()
            prof.disable()
            spent += time.perf_counter() - t0
            if learner is not None:
                learner.drain()  # the learner's process, not the worker's time
            while True:  # the supervisor's messages, likewise
                try:
                    run.ctx.metrics.get_nowait()
                except Exception:  # noqa: BLE001  (empty)
                    break
        return counters.get(Counter.ENV_STEPS), spent, pstats.Stats(prof)


def _name(func) -> str:
    path, line, name = func
    return f"{Path(path).name}:{line}({name})" if line else name


def report(algo: str, n: int, spent: float, stats: pstats.Stats, top: int) -> None:
    per_k = 1000.0 / n * 1e3  # seconds → ms per 1000 env steps
    print(f"\n== {algo}: {n:,} env steps in {spent:.2f} s under cProfile "
          f"({n / spent:,.0f} steps/s, {spent * per_k:.1f} ms per 1000 steps)")
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)
    print(f"{'own ms/1k':>10} {'cum ms/1k':>10} {'calls/1k':>9}  function")
    for func, (cc, nc, tt, ct, _) in rows[:top]:
        print(f"{tt * per_k:>10.2f} {ct * per_k:>10.2f} {nc * 1000 / n:>9.0f}  {_name(func)}")
    print("phases (cumulative):")
    for func, (cc, nc, tt, ct, _) in sorted(stats.stats.items(), key=lambda kv: -kv[1][3]):
        if (Path(func[0]).name, func[2]) in PHASES:
            print(f"{'':>10} {ct * per_k:>10.2f} {nc * 1000 / n:>9.0f}  {_name(func)}")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="grid-gprime")
    p.add_argument("--algos", nargs="+", default=["a3c", "ptf-a3c"])
    p.add_argument("--steps", type=int, default=30_000, help="env steps profiled per algorithm")
    p.add_argument("--top", type=int, default=25, help="entries by own time to print")
    ns = p.parse_args()
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (start); "
          f"{ns.task}, {ns.steps:,} env steps per worker")
    for algo in ns.algos:
        report(algo, *profile_worker(algo, ns.task, ns.steps), ns.top)
    print(f"\nload average {' '.join(open('/proc/loadavg').read().split()[:3])} (end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
