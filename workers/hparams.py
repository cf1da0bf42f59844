"""A run's hyper-parameters and final metrics for TensorBoard's HPARAMS tab.

The summaries go into the run's own event file (not a sub-run, as ``SummaryWriter.add_hparams``
would make), so each run folder is one row of the table, its metrics read from its own scalars.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
from torch.utils.tensorboard.summary import hparams

from a3c_ptf.config import Config

FINAL_RETURN = "hparams/final_discounted_return"
STEPS_TO_THRESHOLD = "hparams/steps_to_threshold"
#: Optimal mean discounted return of the grid maps (the experiments' optimum, per layout); the
#: threshold is 90 % of it, as in the experiments' "steps to threshold". Other tasks have none.
GRID_OPTIMUM = {"W": 4.25, "W_prime": 4.26}
THRESHOLD_FRACTION = 0.9
#: Log points averaged before comparing with the threshold (one noisy interval is not a hit).
WINDOW = 5


def threshold_of(config: Config) -> float | None:
    if config.task is None and config.env != "grid":
        return None
    from workers.common import resolve_task
    from envs.tasks import get_task

    _, name = resolve_task(config)
    task = get_task(name) if name else None
    if task is None or task.domain != "grid" or config.goal is not None or config.env_kwargs:
        return None  # a moved goal or changed map has no known optimum
    return THRESHOLD_FRACTION * GRID_OPTIMUM[task.kwargs["layout"]]


def steps_to_threshold(progress_csv: Path, threshold: float) -> int | None:
    """First logged env step where the mean of the last WINDOW interval returns reaches it."""
    steps, values = [], []
    with open(progress_csv, newline="") as f:
        for row in csv.DictReader(f):
            if row.get("discounted_return"):
                steps.append(int(row["env_steps"]))
                values.append(float(row["discounted_return"]))
    for i in range(WINDOW - 1, len(values)):
        if np.mean(values[i - WINDOW + 1:i + 1]) >= threshold:
            return steps[i]
    return None


def _value(v):
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, (list, tuple)):
        return " ".join(map(str, v))
    return v


def write_hparams(writer, config: Config, run_dir: Path, step: int, recent_returns,
                  source_names: list[str]) -> None:
    """The configuration and the final metrics into ``writer``'s own event file (``writer``: a
    :class:`workers.disk.SafeSummaryWriter`)."""
    hp = {k: _value(v) for k, v in config.to_dict().items()}
    hp["option_sources"] = " ".join(source_names)
    metrics = {}
    if len(recent_returns):
        metrics[FINAL_RETURN] = float(np.mean(recent_returns))
    thr = threshold_of(config)
    if thr is not None and (run_dir / "progress.csv").exists():
        reached = steps_to_threshold(run_dir / "progress.csv", thr)
        # Not reached within the run: the budget, as the experiments count a miss.
        metrics[STEPS_TO_THRESHOLD] = float(config.total_steps if reached is None else reached)
    # TensorBoard takes the table's columns from the first run it finds, so every run names
    # both metrics; the values shown are the scalars below (a run without one shows a blank).
    for summary in hparams(hp, {FINAL_RETURN: 0.0, STEPS_TO_THRESHOLD: 0.0}):
        writer.add_summary(summary)
    for tag, value in metrics.items():
        if math.isfinite(value):
            writer.add_scalar(tag, value, step)
