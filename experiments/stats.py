"""Learning-curve statistics: resampling, smoothing, bootstrap intervals, IQM, thresholds, AUC.

Conventions (docs/RESULTS.md repeats them):
- each seed's curve is linearly interpolated onto a common grid of env steps ``0..budget``
  (the first / last logged value is held before / after the logged range);
- steps to the threshold use that curve smoothed by a centred running mean; AUC and the final
  return use it unsmoothed. The grid has as many intervals as the experiment runner's runs have
  progress rows (``GRID_POINTS`` = ``runner.ROWS_PER_RUN``, one row per 0.5 % of the budget in
  env steps), so for those runs the grid is the rows' own resolution; older runs logged by wall
  time have coarser rows, and the report states every figure's row spacing;
- intervals are 95 % percentile bootstraps over seeds (``scipy.stats.bootstrap``, fixed seed);
- IQM is the 25 %-trimmed mean across seeds (Agarwal et al. 2021; rliable's ``iqm``).
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import stats as sps

CONFIDENCE = 0.95
N_RESAMPLES = 2000
BOOTSTRAP_SEED = 0
GRID_POINTS = 200  # intervals of the common env-step grid (= the runner's rows per run)
SMOOTH_WINDOW = 5  # grid points in the running mean
FINAL_FRACTION = 0.1  # the final return averages the last 10 % of the budget
THRESHOLD_FRACTION = 0.9


# --- reading one run ------------------------------------------------------------------------
def read_progress(path: str | Path) -> dict[str, np.ndarray]:
    """A run's progress.csv as float columns (blank = NaN), cleaned for resumed runs.

    A resumed run appends to the file: rows the crashed attempt wrote past its last checkpoint
    reappear with smaller env steps (those stale rows are dropped), and ``wall_s`` restarts at 0
    (later attempts are shifted so wall time keeps counting).
    """
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    names = list(rows[0])
    kept: list[dict[str, float]] = []
    offset, last_wall = 0.0, -math.inf
    for r in rows:
        row = {k: _float(r.get(k)) for k in names}
        if row["wall_s"] + offset < last_wall:  # a new attempt: its clock starts again
            offset = last_wall
        row["wall_s"] += offset
        last_wall = row["wall_s"]
        while kept and kept[-1]["env_steps"] > row["env_steps"]:
            kept.pop()  # written after the checkpoint this attempt resumed from
        kept.append(row)
    return {k: np.array([r[k] for r in kept], dtype=float) for k in names}


def _float(text) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.nan


def curve(progress: dict[str, np.ndarray], metric: str = "discounted_return"):
    """(env steps, metric) of the rows where the metric was logged."""
    if not progress or metric not in progress:
        return np.zeros(0), np.zeros(0)
    x, y = progress["env_steps"], progress[metric]
    ok = np.isfinite(x) & np.isfinite(y)
    return x[ok], y[ok]


def wall_at_step(progress: dict[str, np.ndarray], step: float) -> float:
    """Wall seconds (since the run started) when the run reached ``step`` env steps."""
    x, w = progress["env_steps"], progress["wall_s"]
    if len(x) == 0 or step > x[-1]:
        return math.nan
    return float(np.interp(step, x, w))


def sps_after_warmup(progress: dict[str, np.ndarray], warmup_fraction: float = 0.1) -> float:
    """Env steps per second after the first ``warmup_fraction`` of the run's steps.

    The slope of steps over wall time from the last row at or before the warm-up point to the
    first row at the final step count, i.e. the time-weighted mean of the ``sps`` column; it
    leaves out start-up (rows at 0 steps) and shutdown (rows after the last step).
    """
    x, w = progress.get("env_steps", np.zeros(0)), progress.get("wall_s", np.zeros(0))
    if len(x) < 2 or x[-1] <= 0:
        return math.nan
    i = max(int(np.searchsorted(x, warmup_fraction * x[-1], side="right")) - 1, 0)
    j = int(np.argmax(x >= x[-1]))
    if j <= i or w[j] <= w[i]:
        return math.nan
    return float((x[j] - x[i]) / (w[j] - w[i]))


# --- curves ---------------------------------------------------------------------------------
def step_grid(budget: float, points: int = GRID_POINTS) -> np.ndarray:
    """``points + 1`` equally spaced env-step values from 0 to ``budget``."""
    return np.linspace(0.0, float(budget), points + 1)


def resample(x, y, grid) -> np.ndarray:
    """Linear interpolation of one curve onto ``grid`` (ends held; all-NaN if no data)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    if len(x) == 0:
        return np.full(len(grid), np.nan)
    order = np.argsort(x, kind="stable")
    return np.interp(grid, x[order], y[order])


def smooth(y, window: int = SMOOTH_WINDOW) -> np.ndarray:
    """Centred running mean; near the ends the window shrinks symmetrically (keeps lines exact)."""
    y = np.asarray(y, float)
    half = max(window, 1) // 2
    out = np.empty_like(y)
    n = len(y)
    for i in range(n):
        h = min(half, i, n - 1 - i)
        out[i] = y[i - h:i + h + 1].mean()
    return out


def steps_to_threshold(x, y, threshold: float) -> float | None:
    """First env step where the curve reaches ``threshold`` (linear between points), or None."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    above = np.nonzero(y >= threshold)[0]
    if len(above) == 0:
        return None
    i = int(above[0])
    if i == 0:
        return float(x[0])
    x0, x1, y0, y1 = x[i - 1], x[i], y[i - 1], y[i]
    return float(x0 + (threshold - y0) / (y1 - y0) * (x1 - x0))


def row_spacing(x) -> float:
    """Median env steps between a run's consecutive progress rows (its curve's resolution)."""
    x = np.sort(np.asarray(x, float))
    return float(np.median(np.diff(x))) if len(x) > 1 else math.nan


def auc(x, y, budget: float) -> float:
    """Area under the curve over [0, budget], divided by the budget (the mean return in training)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    keep = x <= budget
    return float(np.trapezoid(y[keep], x[keep]) / budget)


def final_value(x, y, budget: float, fraction: float = FINAL_FRACTION) -> float:
    """Mean of the curve over the last ``fraction`` of the budget."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    sel = (x >= (1 - fraction) * budget) & (x <= budget)
    return float(y[sel].mean()) if sel.any() else math.nan


def initial_value(x, y, budget: float, fraction: float = FINAL_FRACTION) -> float:
    """Mean of the curve over the first ``fraction`` of the budget."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    sel = (x >= 0) & (x <= fraction * budget)
    return float(y[sel].mean()) if sel.any() else math.nan


def threshold(target: float, initial: float = 0.0, fraction: float = THRESHOLD_FRACTION) -> float:
    """``fraction`` of the way from ``min(0, initial)`` to ``target``.

    With non-negative returns (grid, reacher) this is plainly ``fraction × target``; pinball's
    returns start negative, where 90 % of a negative number would lie above it.
    """
    low = min(0.0, initial)
    return low + fraction * (target - low)


# --- across seeds ---------------------------------------------------------------------------
def iqm(values, axis=None):
    """Interquartile mean: the mean of the middle 50 % (25 % trimmed from each end)."""
    return sps.trim_mean(np.asarray(values, float), 0.25, axis=axis)


def bootstrap_ci(values, statistic=np.mean, confidence: float = CONFIDENCE,
                 n_resamples: int = N_RESAMPLES, seed: int = BOOTSTRAP_SEED):
    """(statistic, low, high) with a percentile bootstrap over ``values`` (axis 0).

    ``values`` may be 2-D (seeds × grid points): then each is an array over the grid. With
    fewer than two seeds the interval is NaN; equal values give a zero-width interval.
    """
    data = np.asarray(values, float)
    point = statistic(data, axis=0)
    if data.shape[0] < 2:
        nan = np.full_like(np.asarray(point, float), np.nan)
        return point, nan, nan
    if np.all(data == data[0]):
        return point, np.asarray(point, float).copy(), np.asarray(point, float).copy()
    res = sps.bootstrap((data,), statistic, confidence_level=confidence,
                        n_resamples=n_resamples, method="percentile", axis=0, vectorized=True,
                        random_state=np.random.default_rng(seed))
    return point, res.confidence_interval.low, res.confidence_interval.high


@dataclass
class Estimate:
    """A statistic across seeds with its 95 % bootstrap interval."""

    value: float
    low: float
    high: float

    @classmethod
    def of(cls, values, statistic=np.mean) -> "Estimate":
        if len(values) == 0:
            return cls(math.nan, math.nan, math.nan)
        v, lo, hi = bootstrap_ci(np.asarray(values, float), statistic)
        return cls(float(v), float(lo), float(hi))

    def fmt(self, digits: int = 3, scale: float = 1.0) -> str:
        if not math.isfinite(self.value):
            return "–"
        v = self.value / scale
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            return f"{v:.{digits}f}"
        return f"{v:.{digits}f} [{self.low / scale:.{digits}f}, {self.high / scale:.{digits}f}]"


@dataclass
class MethodSummary:
    """Everything the plots and tables show for one method of a figure."""

    seeds: list[int]
    grid: np.ndarray
    curves: np.ndarray  # seeds × grid, unsmoothed
    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    steps: list[float | None] = field(default_factory=list)  # per seed; None = not reached
    steps_est: Estimate | None = None  # not-reached seeds counted at the budget
    resolution: float = math.nan  # median env steps between progress rows, over the seeds
    auc: Estimate | None = None
    auc_iqm: Estimate | None = None
    final: Estimate | None = None
    final_iqm: Estimate | None = None
    initial: Estimate | None = None

    @property
    def reached(self) -> int:
        return sum(s is not None for s in self.steps)


def first_step_at(grid, curve, value: float, window: int = SMOOTH_WINDOW) -> float | None:
    """The first env step where ``curve`` (on ``grid``), smoothed, reaches ``value`` (None: never).

    The first ``window // 2`` grid points are left out: there the start cuts the window short,
    so the "smoothed" value is a run's first few episodes alone, which can lie above a low
    value (on pinball a first row of 17 episodes at 0.246 counted as reaching 0.229 at step 0).
    """
    skip = max(window, 1) // 2
    return steps_to_threshold(grid[skip:], smooth(curve, window)[skip:], value)


def steps_to_value(summary: "MethodSummary", value: float, window: int = SMOOTH_WINDOW):
    """Per seed, :func:`first_step_at` on the seed's curve."""
    return [first_step_at(summary.grid, c, value, window) for c in summary.curves]


def steps_estimate(steps: list[float | None], budget: float) -> "Estimate":
    """The mean steps over seeds, a seed that never got there counted at the budget."""
    return Estimate.of([budget if v is None else v for v in steps])


def summarize(runs: dict[str, dict[int, tuple]], budget: float, optimum: float | None = None,
              window: int = SMOOTH_WINDOW, points: int = GRID_POINTS,
              other_scale: tuple[str, ...] = ()):
    """Per-method summaries and the threshold used.

    ``runs``: method → {seed: (env steps, values)}. The threshold is 90 % of ``optimum`` if
    given, else of the best method's mean final value (see :func:`threshold`); the methods in
    ``other_scale`` (trained on another reward, so their return is in other units) set no
    threshold.
    """
    grid = step_grid(budget, points)
    out: dict[str, MethodSummary] = {}
    for method, by_seed in runs.items():
        seeds = sorted(by_seed)
        curves = np.array([resample(*by_seed[s], grid) for s in seeds]).reshape(len(seeds),
                                                                             len(grid))
        if len(seeds):
            mean, lo, hi = bootstrap_ci(curves)
        else:
            mean = lo = hi = np.full(len(grid), np.nan)
        s = MethodSummary(seeds, grid, curves, np.asarray(mean), np.asarray(lo), np.asarray(hi))
        spacings = [row_spacing(by_seed[seed][0]) for seed in seeds]
        s.resolution = float(np.nanmedian(spacings)) if np.isfinite(spacings).any() else math.nan
        finals = [final_value(grid, c, budget) for c in curves]
        aucs = [auc(grid, c, budget) for c in curves]
        s.final, s.final_iqm = Estimate.of(finals), Estimate.of(finals, iqm)
        s.auc, s.auc_iqm = Estimate.of(aucs), Estimate.of(aucs, iqm)
        s.initial = Estimate.of([initial_value(grid, c, budget) for c in curves])
        out[method] = s
    finite = [s for m, s in out.items() if math.isfinite(s.final.value) and m not in other_scale]
    if optimum is not None:
        target = optimum
    elif finite:
        target = max(s.final.value for s in finite)
    else:
        return out, math.nan
    initial = min((float(s.mean[0]) for s in finite), default=0.0)
    thr = threshold(target, initial)
    for s in out.values():
        s.steps = steps_to_value(s, thr, window)
        s.steps_est = steps_estimate(s.steps, budget)
    return out, thr
