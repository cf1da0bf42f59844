#!/usr/bin/env python3
"""What a lagging option learner does to PTF-A3C: time and env steps to 90 % against R.

  python benchmarks/update_ratio.py [--task grid-gprime] [--workers 2] [--ratios 1 0.5 0.25]
                                    [--seeds 5]

Each run is ``launch.py --algo ptf-a3c --option-update-ratio R`` with the experiment runner's
logging flags (a progress row every 1/200 of the 300k budget), read as the scaling study reads
its runs: env steps and wall seconds from launch to 90 % of the task's optimum (the smoothed
curve's first crossing), and env steps/s after warm-up. R caps the learner's option-value
updates per arriving transition, so a lower R leaves the workers the learner's spare cycles.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from experiments.figures import GRID_OPTIMUM  # noqa: E402
from experiments.stats import (GRID_POINTS, curve, read_progress, resample, smooth,  # noqa: E402
                               sps_after_warmup, step_grid, steps_to_threshold, threshold,
                               wall_at_step)

BUDGET = 300_000


def one_run(task: str, workers: int, ratio: float, seed: int) -> tuple[float, float, float]:
    """(env steps to 90 %, wall s to 90 %, env steps/s) of one run; NaN where never reached."""
    with tempfile.TemporaryDirectory() as d:
        subprocess.run([sys.executable, "launch.py", "--algo", "ptf-a3c", "--task", task,
                        "--workers", str(workers), "--seed", str(seed),
                        "--total-steps", str(BUDGET), "--logdir", d, "--run-name", "run",
                        "--log-every", "2", "--checkpoint-every", "60",
                        "--log-every-steps", str(BUDGET // GRID_POINTS),
                        "--option-update-ratio", str(ratio)],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=ROOT)
        progress = read_progress(Path(d) / "run" / "progress.csv")
    grid = step_grid(BUDGET)
    x, y = curve(progress)
    optimum = GRID_OPTIMUM["W_prime" if "Wprime" in task else "W"]
    steps = steps_to_threshold(grid, smooth(resample(x, y, grid)), threshold(optimum))
    if steps is None:
        return np.nan, np.nan, sps_after_warmup(progress)
    return float(steps), wall_at_step(progress, steps), sps_after_warmup(progress)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="grid-gprime", choices=("grid-g", "grid-gprime"))
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--ratios", type=float, nargs="+", default=[1.0, 0.5, 0.25])
    p.add_argument("--seeds", type=int, default=5, help="seeds 1..N")
    args = p.parse_args()
    print(f"load average {open('/proc/loadavg').read().split()[:3]} (start)")
    for ratio in args.ratios:
        runs = np.array([one_run(args.task, args.workers, ratio, s)
                         for s in range(1, args.seeds + 1)])
        steps, walls, sps = runs.T
        reached = int(np.isfinite(walls).sum())
        print(f"{args.task} workers {args.workers} R {ratio:<5}  steps/s {np.mean(sps):8,.0f}  "
              f"env steps to 90 % {np.nanmean(steps) / 1e3:5.0f}k  wall s to 90 % "
              f"{np.nanmean(walls):5.1f} (reached {reached}/{args.seeds}; per seed "
              f"{', '.join(f'{w:.1f}' for w in walls)})")
    print(f"load average {open('/proc/loadavg').read().split()[:3]} (end)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
