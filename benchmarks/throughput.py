#!/usr/bin/env python3
"""Training throughput: env steps/s of A3C and PTF-A3C for 1 and 2 workers, and the ceiling.

  python benchmarks/throughput.py [--steps 150000] [--tasks grid-gprime pinball-gprime]
  python benchmarks/throughput.py --repeat 6 --steps 60000   (PTF-A3C's 1-worker ratio to A3C)

Each line is one short real training run (the supervisor, its workers and, for PTF-A3C, the
option learner); steps/s is measured between the first and the last progress row, so process
start-up is not counted (``--warmup-steps N``: nor the first N env steps). The env-only ceiling
runs the same number of processes stepping the env with random actions and no network. PTF-A3C
uses the shipped sources of the domain.
"""
from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import torch.multiprocessing as mp  # noqa: E402

from a3c_ptf.checkpoint import load_checkpoint  # noqa: E402
from a3c_ptf.config import Config  # noqa: E402
from workers.supervisor import train  # noqa: E402


def _random_steps(task: str, seconds: float, out) -> None:
    import envs  # noqa: F401
    from envs.tasks import make_task

    env = make_task(task)
    env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(1000):
            _, _, term, trunc, _ = env.step(env.action_space.sample())
            if term or trunc:
                env.reset()
        n += 1000
    out.put(n / (time.perf_counter() - t0))


def env_ceiling(task: str, workers: int, seconds: float = 5.0) -> float:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_random_steps, args=(task, seconds, out)) for _ in range(workers)]
    for p in procs:
        p.start()
    total = sum(out.get() for _ in procs)
    for p in procs:
        p.join()
    return total


def training_speed(algo: str, task: str, workers: int, steps: int, learner_nice: int = 0,
                   ptf_fields: dict | None = None, warmup_steps: int = 0) -> dict:
    """One run's env steps/s from its first progress row past ``warmup_steps`` env steps to its
    last; ``ptf_fields`` are Config fields set for the PTF runs only."""
    extra = dict(ptf_fields or {}) if algo.startswith("ptf") else {}
    with tempfile.TemporaryDirectory() as d:
        cfg = Config(algo=algo, task=task, workers=workers, total_steps=steps, logdir=d,
                     run_name="bench", log_every=1.0, checkpoint_every=1e9, seed=1,
                     learner_nice=learner_nice, **extra)
        assert train(cfg, quiet=True) == 0
        with open(Path(d) / "bench" / "progress.csv") as f:
            rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) > warmup_steps]
        first, last = rows[0], rows[-1]
        dt = float(last["wall_s"]) - float(first["wall_s"])
        sps = (int(last["env_steps"]) - int(first["env_steps"])) / dt
        counters = load_checkpoint(Path(d) / "bench")[0]["counters"]
        return {"sps": sps, "option_updates": counters["option_updates"],
                "rollout": counters["env_steps"] / max(counters["updates"], 1),
                "wall": float(last["wall_s"]), "env_steps": counters["env_steps"]}


def repeated(ns) -> int:
    """``--repeat``: each algorithm's 1-worker steps/s, in turn, ``ns.repeat`` times per task."""
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (start)")
    for task in ns.tasks:
        ratios = {a: [] for a in ns.algos if a != "a3c"}
        for i in range(ns.repeat):
            runs = {a: training_speed(a, task, 1, ns.steps, ns.learner_nice, ns.set,
                                      ns.warmup_steps)
                    for a in (ns.algos if i % 2 == 0 else ns.algos[::-1])}
            sps = {a: r["sps"] for a, r in runs.items()}
            line = "  ".join(f"{a} {r['sps']:,.0f} ({r['rollout']:.1f} steps/rollout)"
                             for a, r in runs.items())
            for a in ratios:
                ratios[a].append(sps[a] / sps["a3c"])
            print(f"{task:15s} pair {i + 1}  {line} steps/s  "
                  + "  ".join(f"{a} {r[-1]:.3f}× A3C" for a, r in ratios.items()), flush=True)
        for a, r in ratios.items():
            print(f"{task:15s} {a}: median {statistics.median(r):.3f}× A3C's steps/s over "
                  f"{len(r)} pairs (min {min(r):.3f}, max {max(r):.3f})", flush=True)
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (end)")
    return 0


def _field(text: str) -> tuple:
    """``FIELD=VALUE`` → (field, value), VALUE a Python literal (else the string itself)."""
    name, sep, value = text.partition("=")
    if not sep or name not in {f.name for f in dataclasses.fields(Config)}:
        raise argparse.ArgumentTypeError(f"{text!r}: give FIELD=VALUE with FIELD a Config field "
                                         f"(python launch.py --help lists them, dashes as _)")
    try:
        return name, ast.literal_eval(value)
    except (ValueError, SyntaxError):
        return name, value


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=150_000, help="env steps per run and worker")
    p.add_argument("--tasks", nargs="+", default=["grid-gprime", "pinball-gprime"])
    p.add_argument("--algos", nargs="+", default=["a3c", "ptf-a3c"])
    p.add_argument("--workers", nargs="+", type=int, default=[1, 2])
    p.add_argument("--learner-nice", type=int, default=0, help="the PTF runs' --learner-nice")
    p.add_argument("--set", nargs="+", default=[], metavar="FIELD=VALUE", type=_field,
                   help="Config fields for the PTF runs, e.g. --set option_update_ratio=0.25 "
                        "learning_starts=1000000000 (Python literals)")
    p.add_argument("--warmup-steps", type=int, default=0, metavar="N",
                   help="measure from the first progress row past N env steps (per worker), so "
                        "that start-up (numba's cache loading, the sources' memo filling) is "
                        "left out")
    p.add_argument("--no-ceiling", action="store_true", help="skip the env-only ceiling")
    p.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="run the algorithms in turn N times (1 worker each) and print every "
                        "pair's ratio to A3C and their median: a drift of the machine's speed "
                        "then falls on both alike")
    ns = p.parse_args()
    ns.set = dict(ns.set)
    if ns.repeat > 1:
        if "a3c" not in ns.algos:
            p.error("--repeat needs a3c among --algos (its ratios are to A3C's steps/s)")
        return repeated(ns)
    for task in ns.tasks:
        for w in [] if ns.no_ceiling else ns.workers:
            print(f"{task:15s} workers {w}  env-only ceiling        {env_ceiling(task, w):>9,.0f} "
                  f"steps/s", flush=True)
        for algo in ns.algos:
            base = None
            for w in ns.workers:
                r = training_speed(algo, task, w, ns.steps * w, ns.learner_nice, ns.set,
                                   ns.warmup_steps * w)
                base = base or r["sps"]
                extra = ""
                if algo != "a3c":
                    extra = (f"  option updates/s {r['option_updates'] / r['wall']:,.0f}"
                             f" (learner nice {ns.learner_nice})")
                print(f"{task:15s} workers {w}  {algo:8s} training  {r['sps']:>9,.0f} steps/s  "
                      f"({r['sps'] / base:.2f}× 1 worker){extra}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
