#!/usr/bin/env python3
"""Where a worker's time goes: cProfile of the A3C and the PTF-A3C worker on one task.

  python benchmarks/worker_profile.py [--task grid-gprime] [--steps 30000] [--top 25]
                                     [--plain | --interleave [--parts]] [--cache PART ...]
                                     [--preset paper]

Each algorithm's worker is built as ``--serial`` builds it (workers/serial.py: the run
context, the worker class, its seams), and its ``rollout_and_update`` (Alg. 1: the rollout, the
returns, the loss, the Hogwild step, for PTF the options, the sources, the transfer term and
the push to the learner) runs under cProfile until ``--steps`` env steps. Between rollouts,
outside the profile, PTF's option learner takes what was pushed (as in a run, where it is
another process), so option learning starts after ``learning_starts`` and the workers pull
its network as they would. Printed per algorithm: env steps/s inside the profile (cProfile
slows Python calls, so it is below a run's), then the top entries by own time, in ms per 1000
env steps, and a few cumulative ones that group a worker's phases. ``--plain`` times the same
rollouts without the profiler and prints PTF-A3C's steps/s as a multiple of A3C's;
``--interleave`` does so with the two workers' rollouts taken in turn, in an order that flips
each round (a drift of the machine's speed then falls on both alike, and so does following the
learner's step), and ``--parts`` adds where each worker's time went, in µs per env step;
``--cache push options`` makes those PTF parts free (an ablation: what the worker would
make without them). ``--preset default`` builds the runs as ``launch.py`` builds them with no
flags (on pinball: eight options, the relative scale); the paper's preset is the default here.
"""
from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from a3c_ptf.config import PRESETS  # noqa: E402
from a3c_ptf.presets import resolve  # noqa: E402
from a3c_ptf.contract import Counter  # noqa: E402
from workers.serial import SerialRun  # noqa: E402

#: Env steps before the measurement starts (the learner's ``learning_starts`` and the first
#: updates, whose costs differ from the run's).
WARMUP = 5_000

#: Cumulative entries that show a worker's phases, as (file, function): those the profile has.
PHASES = {("a3c_worker.py", "rollout_and_update"), ("policy_worker.py", "step_with_policy"),
          ("call_and_return.py", "play_rollout"), ("call_and_return.py", "__call__"),
          ("call_and_return.py", "refresh"), ("policy_worker.py", "transfer_term"),
          ("policy_worker.py", "attach"), ("policy_worker.py", "apply_update"),
          ("policy_worker.py", "push_transitions"), ("call_and_return.py", "applicability_mask"),
          ("seams.py", "push_gradients"), ("seams.py", "pull_parameters"),
          ("seams.py", "push_transitions"), ("_tensor.py", "backward"),
          ("policy_worker.py", "clip_gradients"), ("transfer.py", "transfer_gradients"),
          ("transfer.py", "transfer_output_gradients")}


#: PTF's per-rollout parts that ``--cache`` can make free: the options played with the sources,
#: their mask and the active sources (one compiled call), which then return their first result
#: for each rollout length, and the message to the learner, which then only adds the rollout's
#: counters.
CACHEABLE = ("push", "options")


def cache_parts(worker, parts) -> None:
    """Replace PTF's ``parts`` (of :data:`CACHEABLE`) of ``worker`` by near-free stand-ins."""
    if "push" in parts:  # the rollout's counters still move (they go with the push)
        worker.push_transitions = lambda *args, counts=None, **kwargs: \
            worker.seams.add_counters(**(counts or {}))
    if "options" in parts:
        play, kept = worker.play_options, {}

        def played(states, executed, ended, transfer=None):
            if len(states) not in kept:
                kept[len(states)] = play(states, executed, ended, transfer)
            return kept[len(states)]
        worker.play_options = played


#: The worker methods ``--parts`` times, by the label it prints: every algorithm's update and
#: env step, and PTF-A3C's per-rollout parts.
PARTS = {"apply_update": "the update (Alg. 1 l. 18–22)", "step_with_policy": "env step and π",
         "play_options": "options, sources, mask, Eq. (7)'s term (one call)",
         "transfer_term": "Eq. (7)'s term (sources not stacked)",
         "push_transitions": "the push to the learner"}
#: What ``--parts`` prints for each timed part: :data:`PARTS` and the transfer term's own.
PART_LABELS = {**PARTS, "attach": "L_H's gradient at π's outputs"}


def adding_seconds(spent: dict, key: str, f):
    """``f``, adding the seconds of each call to ``spent[key]``."""
    def run(*args, **kwargs):
        t0 = time.perf_counter()
        try:
            return f(*args, **kwargs)
        finally:
            spent[key] = spent.get(key, 0.0) + time.perf_counter() - t0
    return run


def time_parts(worker, spent: dict) -> None:
    """Wrap ``worker``'s :data:`PARTS` methods (those it has) so that each adds its seconds to
    ``spent``; :class:`TransferTerm.attach` too, for a PTF worker."""
    def timed(key, f):
        return adding_seconds(spent, key, f)

    for name in PARTS:
        if hasattr(worker, name) and (worker.ptf or name in ("apply_update", "step_with_policy")):
            setattr(worker, name, timed(name, getattr(worker, name)))
    if worker.ptf:
        make_term, play = worker.transfer_term, worker.play_with_transfer

        def transfer_term(*args, **kwargs):
            term = make_term(*args, **kwargs)
            term.attach = timed("attach", term.attach)
            return term

        def play_with_transfer(*args, **kwargs):
            played, term = play(*args, **kwargs)
            if "attach" not in vars(term):  # not already wrapped by transfer_term
                term.attach = timed("attach", term.attach)
            return played, term
        worker.transfer_term, worker.play_with_transfer = transfer_term, play_with_transfer


class ProfiledWorker:
    """One algorithm's worker, built as ``--serial`` builds it, stepped a rollout at a time; the
    first ``warmup`` env steps are not counted."""

    def __init__(self, algo: str, task: str, seed: int = 1, cached=(), warmup: int = WARMUP,
                 preset: str = "paper", profile: bool = False, parts: bool = False):
        self._dir = tempfile.TemporaryDirectory()
        cfg = resolve(dict(algo=algo, task=task, workers=1, total_steps=10 ** 9,
                           logdir=self._dir.name, run_name="profile", seed=seed, serial=True,
                           checkpoint_every=1e9, preset=preset))
        self.run = SerialRun(cfg, quiet=True)
        self.run.start_children()
        self.worker, self.learner = self.run.worker, self.run.learner
        if self.worker.ptf:
            cache_parts(self.worker, cached)
        self.counters = self.run.ctx.counters
        self.prof = cProfile.Profile() if profile else None
        self.warmup, self.spent, self.counted_from = warmup, 0.0, None
        self.parts: dict[str, float] = {}  # --parts: seconds per timed method, after warm-up
        if parts:
            time_parts(self.worker, self.parts)

    @property
    def steps(self) -> int:
        """Env steps counted so far."""
        if self.counted_from is None:
            return 0
        return self.counters.get(Counter.ENV_STEPS) - self.counted_from

    def rollout(self) -> None:
        """One ``rollout_and_update``, timed once past the warm-up; then the learner's and the
        supervisor's share, untimed (in a run they are other processes)."""
        if self.counted_from is None and self.counters.get(Counter.ENV_STEPS) >= self.warmup:
            self.counted_from = self.counters.get(Counter.ENV_STEPS)
            self.parts.clear()
        counting = self.counted_from is not None
        t0 = time.perf_counter()
        if self.prof is not None and counting:
            self.prof.enable()
        self.worker.rollout_and_update()
        if self.prof is not None and counting:
            self.prof.disable()
        if counting:
            self.spent += time.perf_counter() - t0
        if self.learner is not None:  # Alg. 2 on what was pushed, and a new version to pull
            self.learner.step(max_updates=math.inf)
        while True:
            try:
                self.run.ctx.metrics.get_nowait()
            except Exception:  # noqa: BLE001  (empty)
                break

    def close(self) -> None:
        self._dir.cleanup()


def profile_worker(algo: str, task: str, steps: int, seed: int = 1, plain: bool = False,
                   cached=(), warmup: int = WARMUP, preset: str = "paper"):
    """(env steps, seconds, pstats.Stats or None) of ``steps`` env steps of one worker, the first
    ``warmup`` steps not counted; ``plain``: timed without the profiler."""
    w = ProfiledWorker(algo, task, seed, cached, warmup, preset, profile=not plain)
    try:
        while w.steps < steps:
            w.rollout()
        return w.steps, w.spent, (pstats.Stats(w.prof) if w.prof is not None else None)
    finally:
        w.close()


def interleaved(algos, task: str, steps: int, cached=(), preset: str = "paper",
                parts: bool = False):
    """{algo: (env steps, seconds, {part: seconds})} with the workers' rollouts taken in turn,
    without the profiler: a slow spell of the machine falls on every algorithm alike."""
    ws = {a: ProfiledWorker(a, task, cached=cached, preset=preset, parts=parts) for a in algos}
    try:
        turn = list(ws.values())
        while min(w.steps for w in ws.values()) < steps:
            for w in turn:
                w.rollout()
            # The order flips each round: a rollout run right after the learner's step (PTF's,
            # untimed) starts on caches that step has filled, and no algorithm should always
            # be the one that does.
            turn.reverse()
        return {a: (w.steps, w.spent, w.parts) for a, w in ws.items()}
    finally:
        for w in ws.values():
            w.close()


def _name(func) -> str:
    path, line, name = func
    return f"{Path(path).name}:{line}({name})" if line else name


def report(algo: str, n: int, spent: float, stats: pstats.Stats | None, top: int) -> None:
    per_k = 1000.0 / n * 1e3  # seconds → ms per 1000 env steps
    how = "under cProfile" if stats is not None else "(no profiler)"
    print(f"\n== {algo}: {n:,} env steps in {spent:.2f} s {how} "
          f"({n / spent:,.0f} steps/s, {spent * per_k:.1f} ms per 1000 steps)")
    if stats is None:
        return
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
    p.add_argument("--plain", action="store_true",
                   help="time the rollouts without the profiler (its overhead is per call)")
    p.add_argument("--interleave", action="store_true",
                   help="without the profiler, the algorithms' rollouts in turn (the fairest "
                        "ratio on a machine whose speed drifts)")
    p.add_argument("--parts", action="store_true",
                   help="with --interleave: µs per env step in each worker's update and env step "
                        "and in PTF's per-rollout parts (timers around those methods)")
    p.add_argument("--cache", nargs="*", default=[], choices=CACHEABLE, metavar="PART",
                   help=f"PTF parts made free, an ablation: any of {', '.join(CACHEABLE)}")
    p.add_argument("--preset", default="paper", choices=PRESETS,
                   help="the runs' --preset: paper (as this file's stored figures were measured) or "
                        "default (what launch.py runs with no flags)")
    ns = p.parse_args()
    print(f"load average {' '.join(open('/proc/loadavg').read().split()[:3])} (start); "
          f"{ns.task}, {ns.steps:,} env steps per worker")
    per_step = {}
    if ns.parts and not ns.interleave:
        p.error("--parts goes with --interleave")
    if ns.interleave:
        for algo, (n, spent, parts) in interleaved(ns.algos, ns.task, ns.steps, ns.cache,
                                                   ns.preset, ns.parts).items():
            per_step[algo] = spent / n
            report(algo, n, spent, None, ns.top)
            for name, seconds in sorted(parts.items(), key=lambda kv: -kv[1]):
                print(f"{seconds / n * 1e6:>10.2f} µs/step  {name} ({PART_LABELS[name]})")
            if parts:
                print(f"{(spent - sum(parts.values())) / n * 1e6:>10.2f} µs/step  the rest")
    for algo in ns.algos if not ns.interleave else ():
        n, spent, stats = profile_worker(algo, ns.task, ns.steps, plain=ns.plain,
                                         cached=ns.cache, preset=ns.preset)
        per_step[algo] = spent / n
        report(algo, n, spent, stats, ns.top)
    if "a3c" in per_step and len(per_step) > 1:
        for algo, t in per_step.items():
            if algo != "a3c":
                print(f"\n{algo}: {per_step['a3c'] / t:.3f}× A3C's steps/s"
                      + (f" (cached: {', '.join(ns.cache)})" if ns.cache else ""))
    print(f"\nload average {' '.join(open('/proc/loadavg').read().split()[:3])} (end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
