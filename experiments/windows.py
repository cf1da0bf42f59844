"""Windowed means of any run's progress.csv: how a run's diagnostics move, window by window.

  python -m experiments.windows RUN_DIR [RUN_DIR ...] [--from 2e6] [--to 3.4e6] [--window 1e5]
                                [--metrics discounted_return success_rate action_std grad_norm]

Each row is the mean of the progress rows whose env step falls in one window; a run folder or
its progress.csv may be given. The stored runs of ``experiments/results`` and the resumed runs
of docs/TRANSFER.md's round 16 are read this way (a metric a row leaves empty is skipped).
"""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from experiments.stats import read_progress

DEFAULT_METRICS = ("discounted_return", "success_rate", "action_std", "mean_saturation",
                   "grad_norm")


def window_means(progress: dict[str, np.ndarray], metrics, start: float, stop: float,
                 width: float) -> list[tuple[float, list[float]]]:
    """[(window start, [mean of each metric, nan where it has no value])] for the windows of
    ``width`` env steps from ``start`` to ``stop`` that hold at least one row."""
    steps = progress["env_steps"]
    rows = []
    for lo in np.arange(start, stop, width):
        inside = (steps >= lo) & (steps < min(lo + width, stop))
        if not inside.any():
            continue
        means = []
        for m in metrics:
            values = progress[m][inside]
            values = values[~np.isnan(values)]
            means.append(float(values.mean()) if len(values) else math.nan)
        rows.append((float(lo), means))
    return rows


def _progress_file(path: str) -> Path:
    p = Path(path)
    p = p / "progress.csv" if p.is_dir() else p
    if not p.is_file():
        raise ValueError(f"{path}: no progress.csv there (give a run folder or a progress.csv)")
    return p


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.windows", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", metavar="RUN_DIR", help="run folders or progress.csv files")
    p.add_argument("--from", dest="start", type=float, default=0.0, help="first env step")
    p.add_argument("--to", dest="stop", type=float, default=math.inf, help="last env step")
    p.add_argument("--window", type=float, default=100_000, help="env steps per window")
    p.add_argument("--metrics", nargs="+", default=list(DEFAULT_METRICS),
                   help="progress.csv columns (default: %(default)s)")
    ns = p.parse_args(argv)
    try:
        if ns.window <= 0:
            raise ValueError(f"--window must be positive (got {ns.window:g})")
        for run in ns.runs:
            progress = read_progress(_progress_file(run))
            missing = [m for m in ns.metrics if m not in progress]
            if missing:
                raise ValueError(f"{run}: no column {', '.join(missing)}; it has: "
                                 f"{', '.join(k for k in progress if k != 'env_steps')}")
            stop = min(ns.stop, float(progress["env_steps"].max()) + 1)
            print(run)
            print("  " + " ".join(f"{h:>12s}" for h in ("env steps", *ns.metrics)))
            for lo, means in window_means(progress, ns.metrics, ns.start, stop, ns.window):
                print("  " + f"{lo:12,.0f} " + " ".join(f"{v:12.3f}" for v in means))
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
