"""Scaling study: throughput and time to the threshold against the number of workers.

A3C and PTF-A3C on grid-gprime (or grid-g) with 1, 2, 4, 8 workers, one run at a time (so runs do not
compete for the cores). Measured per run: env steps/s after warm-up (progress.csv), wall seconds
to 90 % of the optimum, and the option learner's updates/s (its ``option_updates`` counter over
the run's wall time).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from experiments.data import completed, figure_dir, load_progress
from experiments.figures import A3C, BUDGET, GRID_OPTIMUM, PTF_A3C, Figure
from experiments.stats import (curve, first_step_at, resample, sps_after_warmup, step_grid,
                               threshold, wall_at_step)

DEFAULT_WORKERS = (1, 2, 4, 8)
ALGOS = {"A3C": A3C, "PTF-A3C": PTF_A3C}


def method_name(algo: str, workers: int) -> str:
    return f"{algo} w{workers}"


#: The grid tasks the study runs on; the first is the default (its folder is ``scaling``).
TASKS = ("grid-gprime", "grid-g")


def figure_name(task: str = TASKS[0]) -> str:
    return "scaling" if task == TASKS[0] else f"scaling-{task}"


def scaling_figure(workers=DEFAULT_WORKERS, budget: int = BUDGET["grid"],
                   seeds: int = 1, task: str = TASKS[0]) -> Figure:
    """The study as a figure: one method per (algorithm, workers)."""
    if task not in TASKS:
        raise ValueError(f"scaling task {task!r} is unknown; allowed: {', '.join(TASKS)}")
    methods = {method_name(a, w): {**cfg, "workers": int(w)} for a, cfg in ALGOS.items()
               for w in workers}
    panels = tuple((a, tuple(method_name(a, w) for w in workers)) for a in ALGOS)
    target = "g′" if task == "grid-gprime" else "g"
    return Figure(name=figure_name(task), paper="extra", task=task,
                  title=f"A3C and PTF-A3C on {target} (W) with more workers", methods=methods,
                  panels=panels, budget=budget, seeds=seeds, optimum=GRID_OPTIMUM["W"])


def measure(figure: Figure, out: Path, budget: int) -> list[dict]:
    """One row per (algorithm, workers): means over the completed seeds."""
    thr = threshold(figure.optimum)
    grid = step_grid(budget)
    by_method = load_progress(figure, out, budget)
    dones = completed(figure, out, budget)
    rows = []
    for algo in ALGOS:
        for method, cfg in figure.methods.items():
            if not method.startswith(algo + " "):
                continue
            runs = by_method.get(method, {})
            sps, walls, needed, upd, upt = [], [], [], [], []
            for seed, progress in runs.items():
                sps.append(sps_after_warmup(progress))
                x, y = curve(progress)
                steps = first_step_at(grid, resample(x, y, grid), thr)
                walls.append(math.nan if steps is None else wall_at_step(progress, steps))
                needed.append(math.nan if steps is None else float(steps))
                counters = dones[method][seed].get("counters", {})
                wall = dones[method][seed].get("wall_s") or math.nan
                if counters.get("option_updates"):
                    upd.append(counters["option_updates"] / wall)
                    upt.append(counters["option_updates"] /
                               max(counters.get("transitions_received", 0), 1))
            w = int(cfg["workers"])
            reached = [v for v in walls if math.isfinite(v)]
            rows.append({
                "method": algo, "workers": w, "processes": w + (algo != "A3C"),
                "seeds": len(runs), "sps": _mean(sps), "steps_to_threshold": _mean(needed),
                "wall_to_threshold": _mean(reached), "reached": len(reached),
                "option_updates_per_s": _mean(upd), "option_updates_per_transition": _mean(upt)})
    return rows


def _mean(values) -> float:
    values = [v for v in values if math.isfinite(v)]
    return float(np.mean(values)) if values else math.nan


def saturation_note(rows: list[dict], cores: int) -> str:
    """Where adding workers stops paying (SPS gains under 10 %), in words; with an option
    learner, whether the later gains only came from the learner's share of the cores."""
    notes = []
    for algo in ALGOS:
        rs = sorted((r for r in rows if r["method"] == algo and math.isfinite(r["sps"])),
                    key=lambda r: r["workers"])
        if len(rs) < 2:
            continue
        best = rs[0]
        for r in rs[1:]:
            if r["sps"] < 1.1 * best["sps"]:
                break
            best = r
        where = (f"rise up to {best['workers']} workers, the most measured" if best is rs[-1]
                 else f"stop rising beyond {best['workers']} worker(s)")
        note = (f"{algo}: steps/s {where} ({best['processes']} CPU-bound processes on {cores} "
                f"cores; {best['sps']:,.0f} steps/s)")
        first_upd = rs[0].get("option_updates_per_s", math.nan)
        best_upd = best.get("option_updates_per_s", math.nan)
        if best is not rs[0] and math.isfinite(first_upd) and math.isfinite(best_upd) \
                and best_upd < 0.75 * first_upd:
            note += (f", but the gain is the option learner's share of the cores: its "
                     f"updates/s fall from {first_upd:,.0f} to {best_upd:,.0f} "
                     f"({rs[0]['workers']} → {best['workers']} workers)")
        notes.append(note)
    return "; ".join(notes) or "not measured yet"


def write_csv(rows: list[dict], out: Path, name: str = "scaling") -> Path:
    path = figure_dir(out, name) / "scaling.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["method"])
        w.writeheader()
        w.writerows(rows)
    return path


def table(rows: list[dict], cores: int) -> str:
    """The markdown table for docs/RESULTS.md."""
    head = ("| method | workers | processes / cores | seeds | env steps/s | env steps to 90 % | "
            "wall s to 90 % (reached) | option updates/s | option updates / transition |\n"
            "|---|---|---|---|---|---|---|---|---|")
    lines = [head]
    for r in rows:
        lines.append(
            f"| {r['method']} | {r['workers']} | {r['processes']} / {cores} | {r['seeds']} | "
            f"{_f(r['sps'], 0)} | {_k(r.get('steps_to_threshold', math.nan))} | "
            f"{_f(r['wall_to_threshold'], 0)} ({r['reached']}/{r['seeds']})"
            f" | {_f(r['option_updates_per_s'], 0)} | {_f(r['option_updates_per_transition'], 2)} |")
    return "\n".join(lines)


def _k(v: float) -> str:
    return f"{v / 1000:,.0f}k" if isinstance(v, (int, float)) and math.isfinite(v) else "–"


def _f(v: float, digits: int) -> str:
    return f"{v:,.{digits}f}" if isinstance(v, (int, float)) and math.isfinite(v) else "–"
