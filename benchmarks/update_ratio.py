#!/usr/bin/env python3
"""What a lagging option learner does to PTF-A3C: time and env steps to 90 % against R.

  python benchmarks/update_ratio.py [--task grid-gprime] [--workers 2] [--ratios 1 0.5 0.25]
                                    [--seeds 5] [--flags "--self-option true" ...] [--baseline]
                                    [--in-turn]

Each run is ``launch.py --algo ptf-a3c --option-update-ratio R`` with the experiment runner's
logging flags (a progress row every 1/200 of the 300k budget), read as the scaling study reads
its runs: env steps and wall seconds from launch to 90 % of the task's optimum (the smoothed
curve's first crossing), and env steps/s after warm-up. R caps the learner's option-value
updates per arriving transition, so a lower R leaves the workers the learner's spare cycles.
``--flags`` passes more launch.py flags to every PTF-A3C run (several quoted sets: each is a
setting of its own, e.g. ``--flags "" "--learner-nice 5"``); ``--baseline`` first runs A3C on
the same seeds, so that both are measured in one sitting (wall times move with the load);
``--in-turn`` runs each seed's settings one after the other instead of each setting's seeds.
"""
from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from experiments.figures import GRID_OPTIMUM  # noqa: E402
from experiments.stats import (GRID_POINTS, curve, first_step_at, read_progress,  # noqa: E402
                               resample, sps_after_warmup, step_grid, threshold, wall_at_step)

BUDGET = 300_000


def one_run(task: str, workers: int, ratio: float | None, seed: int,
            flags: list[str] = ()) -> tuple[float, float, float]:
    """(env steps to 90 %, wall s to 90 %, env steps/s) of one run; NaN where never reached.
    ``ratio`` None runs A3C."""
    algo = ["--algo", "a3c"] if ratio is None else [
        "--algo", "ptf-a3c", "--option-update-ratio", str(ratio), *flags]
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([sys.executable, "launch.py", *algo, "--task", task,
                        "--workers", str(workers), "--seed", str(seed),
                        "--total-steps", str(BUDGET), "--logdir", d, "--run-name", "run",
                        "--log-every", "2", "--checkpoint-every", "60",
                        "--log-every-steps", str(BUDGET // GRID_POINTS)],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        progress = read_progress(Path(d) / "run" / "progress.csv")
    grid = step_grid(BUDGET)
    x, y = curve(progress)
    optimum = GRID_OPTIMUM["W_prime" if "Wprime" in task else "W"]
    steps = first_step_at(grid, resample(x, y, grid), threshold(optimum))
    if steps is None:
        return np.nan, np.nan, sps_after_warmup(progress)
    return float(steps), wall_at_step(progress, steps), sps_after_warmup(progress)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="grid-gprime", choices=("grid-g", "grid-gprime"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--ratios", type=float, nargs="+", default=[1.0, 0.5, 0.25])
    p.add_argument("--seeds", type=int, default=5, help="seeds 1..N")
    p.add_argument("--flags", nargs="+", default=[""],
                   help='more launch.py flags for the PTF-A3C runs, quoted: --flags '
                        '"--self-option true"; several sets are settings of their own, each run '
                        'with every R: --flags "" "--learner-nice 5"')
    p.add_argument("--baseline", action="store_true", help="run A3C on the same seeds too")
    p.add_argument("--in-turn", action="store_true",
                   help="seed by seed, every setting's run of that seed in turn (A3C first): a "
                        "drift of the machine's speed then falls on every setting alike")
    args = p.parse_args()
    print(f"load average {open('/proc/loadavg').read().split()[:3]} (start)")
    settings = ([(None, "")] if args.baseline else []) + [
        (r, f) for r in args.ratios for f in args.flags]
    seeds = range(1, args.seeds + 1)
    if args.in_turn:
        by_seed = [[one_run(args.task, args.workers, r, s, shlex.split(f)) for r, f in settings]
                   for s in seeds]
        results = {i: [row[i] for row in by_seed] for i in range(len(settings))}
    else:
        results = {i: [one_run(args.task, args.workers, r, s, shlex.split(f)) for s in seeds]
                   for i, (r, f) in enumerate(settings)}
    for i, (ratio, flags) in enumerate(settings):
        steps, walls, sps = np.array(results[i]).T
        reached = int(np.isfinite(walls).sum())
        what = "A3C     " if ratio is None else f"R {ratio:<5} {flags}".rstrip()
        print(f"{args.task} workers {args.workers} {what}  steps/s {np.mean(sps):8,.0f}  "
              f"env steps to 90 % {np.nanmean(steps) / 1e3:5.0f}k  wall s to 90 % "
              f"{np.nanmean(walls):5.1f} (reached {reached}/{args.seeds}; per seed "
              f"{', '.join(f'{w:.1f}' for w in walls)})")
    print(f"load average {open('/proc/loadavg').read().split()[:3]} (end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
