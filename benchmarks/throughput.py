#!/usr/bin/env python3
"""Training throughput: env steps/s of A3C and PTF-A3C for 1 and 2 workers, and the ceiling.

  python benchmarks/throughput.py [--steps 150000] [--tasks grid-gprime pinball-gprime]
  python benchmarks/throughput.py --repeat 6 --steps 60000   (PTF-A3C's 1-worker ratio to A3C)
  python benchmarks/throughput.py --repeat 4 --parts         (and where each worker's time went)

Each line is one short real training run (the supervisor, its workers and, for PTF-A3C, the
option learner); steps/s is measured between the first and the last progress row, so process
start-up is not counted (``--warmup-steps N``: nor the first N env steps). The env-only ceiling
runs the same number of processes stepping the env with random actions and no network. PTF-A3C
uses the shipped sources of the domain.

``--parts`` (with ``--repeat``) times the worker's parts inside the real runs, in µs per env step
past the warm-up: its rollout and update in all, the env step and π, the update with its
backward, clipping and Hogwild step, the pulls, and PTF-A3C's own parts (options and sources,
Eq. (7)'s term, the push). ``benchmarks/worker_profile.py`` times them outside a run, where
the caches are warmer than in one.
"""
from __future__ import annotations

import argparse
import ast
import csv
import dataclasses
import functools
import json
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
from workers import supervisor  # noqa: E402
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


#: The worker's parts ``--parts`` times besides worker_profile.PARTS: (object, method, label).
MORE_PARTS = (("worker", "rollout_and_update", "rollout and update, in all"),
              ("worker", "clip_gradients", "  its clipping"),
              ("seams", "push_gradients", "  its Hogwild step (shared Adam)"),
              ("seams", "pull_parameters", "pull of θ, θ_v"),
              ("options", "refresh", "pull of the option network"))
#: The backward, wherever it runs (the loss's, or with L_H's gradient as a second root).
BACKWARD = "backward"


def _timed_worker(warmup: int, out: str, rank: int, ctx, restart: int = 0) -> None:
    """``--parts``: an A3C / PTF-A3C worker whose parts add up their seconds once it has made
    ``warmup`` env steps; at its end it writes them, with its steps since, into folder ``out``."""
    import torch

    from worker_profile import adding_seconds, time_parts
    from workers.a3c_worker import A3CWorker
    from workers.worker_kit import run_worker

    class Timed(A3CWorker):
        def run(self) -> None:
            spent, counted = {}, [0]
            time_parts(self, spent)
            for owner, name, _ in MORE_PARTS:
                obj = {"worker": self, "seams": self.seams,
                       "options": getattr(self, "options", None)}[owner]
                if obj is not None:
                    setattr(obj, name, adding_seconds(spent, name, getattr(obj, name)))
            torch.autograd.backward = adding_seconds(spent, BACKWARD, torch.autograd.backward)
            update = self.rollout_and_update

            def rollout_and_update() -> None:
                before = self.steps_seen
                update()
                if before < warmup:
                    spent.clear()
                else:
                    counted[0] += self.steps_seen - before
            self.rollout_and_update = rollout_and_update
            super().run()
            (Path(out) / f"parts-worker-{rank}.json").write_text(
                json.dumps({"steps": counted[0], "seconds": spent}))

    run_worker(Timed, rank, ctx, restart)


def training_speed(algo: str, task: str, workers: int, steps: int, learner_nice: int = 0,
                   ptf_fields: dict | None = None, warmup_steps: int = 0,
                   parts: bool = False) -> dict:
    """One run's env steps/s from its first progress row past ``warmup_steps`` env steps to its
    last; ``ptf_fields`` are Config fields set for the PTF runs only; ``parts``: and the
    worker's parts in µs per env step past ``warmup_steps`` (``--parts``)."""
    extra = dict(ptf_fields or {}) if algo.startswith("ptf") else {}
    with tempfile.TemporaryDirectory() as d:
        cfg = Config(algo=algo, task=task, workers=workers, total_steps=steps, logdir=d,
                     run_name="bench", log_every=1.0, checkpoint_every=1e9, seed=1,
                     learner_nice=learner_nice, **extra)
        target = supervisor.worker_target
        if parts:
            supervisor.worker_target = lambda algo: functools.partial(_timed_worker, warmup_steps, d)
        try:
            assert train(cfg, quiet=True) == 0
        finally:
            supervisor.worker_target = target
        with open(Path(d) / "bench" / "progress.csv") as f:
            rows = [r for r in csv.DictReader(f) if int(r["env_steps"]) > warmup_steps]
        first, last = rows[0], rows[-1]
        dt = float(last["wall_s"]) - float(first["wall_s"])
        sps = (int(last["env_steps"]) - int(first["env_steps"])) / dt
        counters = load_checkpoint(Path(d) / "bench")[0]["counters"]
        out = {"sps": sps, "option_updates": counters["option_updates"],
               "rollout": counters["env_steps"] / max(counters["updates"], 1),
               "wall": float(last["wall_s"]), "env_steps": counters["env_steps"]}
        if parts:
            timed = json.loads((Path(d) / "parts-worker-0.json").read_text())
            out["parts"] = {k: 1e6 * v / max(timed["steps"], 1)
                            for k, v in timed["seconds"].items()}
        return out


def repeated(ns) -> int:
    """``--repeat``: each algorithm's 1-worker steps/s, in turn, ``ns.repeat`` times per task."""
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (start)")
    for task in ns.tasks:
        ratios = {a: [] for a in ns.algos if a != "a3c"}
        parts = {a: [] for a in ns.algos}
        for i in range(ns.repeat):
            runs = {a: training_speed(a, task, 1, ns.steps, ns.learner_nice, ns.set,
                                      ns.warmup_steps, ns.parts)
                    for a in (ns.algos if i % 2 == 0 else ns.algos[::-1])}
            for a, r in runs.items():
                parts[a].append(r.get("parts"))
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
        if ns.parts:
            print_parts(task, parts)
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (end)")
    return 0


def print_parts(task: str, parts: dict) -> None:
    """``--parts``: each part's median µs per env step over the runs, per algorithm."""
    from worker_profile import PART_LABELS

    labels = {"rollout_and_update": MORE_PARTS[0][2], **PART_LABELS, BACKWARD: "  its backward",
              **{name: label for _, name, label in MORE_PARTS[1:]}}
    algos = list(parts)
    print(f"{task}: the worker's parts inside the runs, µs per env step (medians)")
    print(f"  {'part':38s}" + "".join(f"{a:>10s}" for a in algos))
    for key, label in labels.items():
        medians = [statistics.median(p.get(key, 0.0) for p in parts[a]) for a in algos]
        if any(medians):
            print(f"  {label:38s}" + "".join(f"{m:10.1f}" for m in medians), flush=True)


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
    p.add_argument("--parts", action="store_true",
                   help="with --repeat: time the worker's parts inside the runs too (µs per env "
                        "step past --warmup-steps, medians per algorithm)")
    p.add_argument("--no-ceiling", action="store_true", help="skip the env-only ceiling")
    p.add_argument("--repeat", type=int, default=1, metavar="N",
                   help="run the algorithms in turn N times (1 worker each) and print every "
                        "pair's ratio to A3C and their median: a drift of the machine's speed "
                        "then falls on both alike")
    ns = p.parse_args()
    ns.set = dict(ns.set)
    if ns.parts and ns.repeat < 2:
        p.error("--parts goes with --repeat N (N ≥ 2): its figures are medians over the runs")
    if ns.parts and set(ns.algos) - {"a3c", "ptf-a3c"}:
        p.error("--parts times the A3C worker's parts: give --algos a3c ptf-a3c")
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
