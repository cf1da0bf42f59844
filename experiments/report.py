"""docs/RESULTS.md: per figure its image, table, runs, sweep wall time and the claims to judge.

Regenerating keeps the verdict a person wrote after each claim (lines ending in
``<!-- verdict:ID -->``); everything else is rewritten from the results folder.
"""
from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path

from experiments import scaling
from experiments.data import (IMAGE_DIR, ROOT, completed, effective_budget, figure_dir,
                              load_curves, runs_with_old_sources, sweeps)
from experiments.figures import DEFAULT, FIGURES, Figure
from experiments.plots import plot_figure, plot_scaling
from experiments.runner import available_cores, fmt_duration
from experiments.stats import (CONFIDENCE, FINAL_FRACTION, GRID_POINTS, SMOOTH_WINDOW,
                               THRESHOLD_FRACTION, steps_estimate, steps_to_value,
                               summarize)

RESULTS_MD = ROOT / "docs" / "RESULTS.md"
PENDING = "_pending — holds / does not hold / mixed, with the numbers_"
SCALING_DEFAULT = "python -m experiments scaling --workers 1 2 4 8"
VERDICT = re.compile(r"\*\*Verdict:\*\* (.*) <!-- verdict:(\S+) -->\s*$")


def sweep_command(records, budget: int, default: str, seeds: int = 0) -> str:
    """The recorded command of the sweep at ``budget`` with the most seeds, from seed 1 where
    one was (a ``--first-seed`` share of a split sweep reruns only its share), else ``default``.
    A sweep of some methods (``--methods``) reruns only those, and one of fewer than ``seeds``
    seeds only some of them, so neither stands for the figure."""
    whole = [r for r in records if r.get("command") and int(r["budget"]) == budget
             and "--methods" not in r["command"] and int(r.get("seeds", 0)) >= seeds]
    return max(whole, key=lambda r: (r.get("first_seed", 1) == 1, r.get("seeds", 0)))[
        "command"] if whole else default


def regenerate_command(figure: Figure, records=(), budget: int = 0) -> str:
    """One line that makes every run behind the numbers shown (the runner keeps the completed
    ones), then plots and reports."""
    seeds = max([int(r.get("seeds", 0)) for r in records
                 if int(r.get("budget", 0)) == budget] + [figure.seeds])
    default = f"python -m experiments run {figure.name} --seeds {seeds}" + (
        f" --budget {budget}" if budget and budget != figure.budget else "")
    return (f"{sweep_command(records, budget, default, seeds)} && "
            f"python -m experiments plot {figure.name} && python -m experiments report")


def kept_verdicts(path: Path) -> dict[str, str]:
    """The verdicts already written in an existing RESULTS.md, by claim id."""
    if not path.exists():
        return {}
    found = {}
    for line in path.read_text().splitlines():
        m = VERDICT.search(line)
        if m and m.group(1).strip() != PENDING:
            found[m.group(2)] = m.group(1).strip()
    return found


def _steps(est) -> str:
    """Env steps in thousands, with the interval."""
    if est is None or not math.isfinite(est.value):
        return "–"
    text = _k(est.value)
    if math.isfinite(est.low) and math.isfinite(est.high):
        text += f" [{_k(est.low)}, {_k(est.high)}]"
    return text


def _k(steps: float) -> str:
    return f"{steps / 1000:,.0f}k" if steps >= 10_000 else f"{steps:,.0f}"


def _pct(fraction: float) -> str:
    return f"{100 * fraction:.3g} %"


def figure_table(figure: Figure, summaries: dict, thr: float, budget: int) -> str:
    """The markdown table of one figure's methods."""
    if figure.metric != "discounted_return":
        lines = ["| method | seeds | first 10 % of the budget | last 10 % | last 10 %, IQM | "
                 "AUC / budget |", "|---|---|---|---|---|---|"]
        for m, s in summaries.items():
            if s.seeds:
                lines.append(f"| {m} | {len(s.seeds)} | {s.initial.fmt(4)} | {s.final.fmt(4)} | "
                             f"{s.final_iqm.fmt(4)} | {s.auc.fmt(4)} |")
        return "\n".join(lines)
    lines = [f"| method | seeds | steps to {thr:.3f} (mean) | reached | AUC / budget | AUC, IQM | "
             f"final return | final, IQM |", "|---|---|---|---|---|---|---|---|"]
    for m, s in summaries.items():
        if not s.seeds:
            continue
        bound = "≥ " if s.reached < len(s.seeds) else ""  # unreached seeds count at the budget
        lines.append(f"| {m} | {len(s.seeds)} | {bound}{_steps(s.steps_est)} | "
                     f"{s.reached}/{len(s.seeds)} | {s.auc.fmt()} | {s.auc_iqm.fmt()} | "
                     f"{s.final.fmt()} | {s.final_iqm.fmt()} |")
    return "\n".join(lines)


def write_summary_csv(figure: Figure, out: Path, summaries: dict, thr: float) -> Path:
    """The table's numbers, machine-readable, beside the runs."""
    path = figure_dir(out, figure) / "summary.csv"
    cols = ("steps_est", "auc", "auc_iqm", "final", "final_iqm", "initial")
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "seeds", "threshold", "reached"] +
                   [f"{c}_{k}" for c in cols for k in ("value", "low", "high")] +
                   ["steps_per_seed"])
        for m, s in summaries.items():
            if not s.seeds:
                continue
            row = [m, len(s.seeds), thr, s.reached]
            for c in cols:
                e = getattr(s, c)
                row += [e.value, e.low, e.high] if e is not None else ["", "", ""]
            row.append(" ".join("not-reached" if v is None else f"{v:.0f}" for v in s.steps))
            w.writerow(row)
    return path


def threshold_text(figure: Figure, summaries: dict, thr: float) -> str:
    pct = _pct(THRESHOLD_FRACTION)
    if figure.metric != "discounted_return":
        return ""
    if figure.optimum is not None:
        return f"Threshold: {pct} of the optimal return {figure.optimum} = {thr:.3f}."
    best = max((s for m, s in summaries.items() if s.seeds and m not in figure.other_scale),
               key=lambda s: s.final.value, default=None)
    name = next((m for m, s in summaries.items() if s is best), "?")
    return (f"Threshold: {pct} of the way from min(0, lowest initial return) to the best final "
            f"return ({name}, {best.final.value:.3f}) = {thr:.3f}." if best else "")


def steps_to_a3c_final_text(figure: Figure, summaries: dict, budget: int) -> str:
    """How soon the default, and each variant of it the figure runs (a method named "PTF-A3C
    default …"), reaches where A3C ends (issue 14's pinball-g line: ≤ 0.6× A3C's env steps): on
    each seed's smoothed curve, the first step at A3C's mean final value."""
    a3c = summaries.get("A3C")
    ours = [m for m, s in summaries.items()
            if (m == DEFAULT or m.startswith(DEFAULT + " ")) and s.seeds]
    if a3c is None or not a3c.seeds or not ours:
        return ""
    value = a3c.final.value
    steps = {m: steps_to_value(summaries[m], value) for m in ("A3C", *ours)}
    est = {m: steps_estimate(v, budget) for m, v in steps.items()}
    got = {m: f"{sum(x is not None for x in v)}/{len(v)}" for m, v in steps.items()}
    a = est["A3C"]
    theirs = ", ".join(f"{m} {_steps(est[m])} ({got[m]}), {est[m].value / a.value:.3f}× A3C's"
                       for m in ours)
    return (f"Steps to A3C's final value ({value:.3f}) on the smoothed curves (a seed that "
            f"never reaches it counts at the budget): A3C {_steps(a)} ({got['A3C']} seeds); "
            f"{theirs}.")


def resolution_text(summaries: dict) -> str:
    """The curves' resolution: env steps between progress rows, per method (median over seeds)."""
    parts = [f"{m} {s.resolution:,.0f}" for m, s in summaries.items()
             if s.seeds and math.isfinite(s.resolution)]
    if not parts:
        return ""
    return ("Curve resolution (env steps between progress rows, median over seeds): "
            + ", ".join(parts) + ".")


def sweep_text(figure: Figure, out: Path) -> str:
    records = sweeps(out, figure)
    if not records:
        return "Sweep wall time: not run yet."
    total = sum(r.get("wall_s", 0) for r in records)
    parts = [f"{r['started'][:16].replace('T', ' ')}: {fmt_duration(r['wall_s'])} "
             f"({r.get('ok', 0)} ran, {r.get('reused', 0)} reused, {r.get('skipped', 0)} complete"
             f"{', ' + str(r['failed']) + ' failed' if r.get('failed') else ''}"
             f"{', ' + str(r['interrupted']) + ' interrupted' if r.get('interrupted') else ''}; "
             f"{r.get('cores', '?')} cores, ≤ {r.get('jobs', '?')} runs at once)"
             for r in records]
    return f"Sweep wall time: {fmt_duration(total)} in all — " + "; ".join(parts) + "."


def _link(image: Path, doc: Path) -> str:
    return Path(os.path.relpath(image, doc.parent)).as_posix()


def figure_section(figure: Figure, out: Path, verdicts: dict, doc: Path = RESULTS_MD,
                   image_dir: Path = IMAGE_DIR, budget: int | None = None) -> str:
    budget = effective_budget(figure, out, budget)
    done = completed(figure, out, budget)
    n_runs = sum(len(v) for v in done.values())
    name = f"{figure.paper} (`{figure.name}`)" if figure.paper != "extra" else f"`{figure.name}`"
    head = [f"## {name} — {figure.title}", "",
            f"Task `{figure.task}`; methods: "
            + "; ".join(f"{m} (`{_flags(o)}`)" for m, o in figure.methods.items()) + ".",
            f"Regenerate: `{regenerate_command(figure, sweeps(out, figure), budget)}`"]
    if figure.notes:
        head.append(figure.notes)
    old_sources = runs_with_old_sources(figure, out, budget)
    if old_sources:
        runs = ", ".join(f"{m} {n} run{'s' * (n > 1)}" for m, n in old_sources.items())
        head.append(f"Left out until rerun (made with source policies retrained since): {runs}.")
    body = []
    if n_runs == 0:
        body.append(f"_No completed runs at budget {budget:,} yet._")
    else:
        summaries, thr = summarize(load_curves(figure, out, budget), budget, figure.optimum,
                                   other_scale=figure.other_scale)
        image = plot_figure(figure, out, budget, image_dir, summaries=summaries)
        write_summary_csv(figure, out, summaries, thr)
        seeds = sorted({s for v in done.values() for s in v})
        body += [f"![{figure.name}]({_link(image, doc)})", "",
                 f"Runs: seeds {_ranges(seeds)}, budget {budget:,} env steps, "
                 f"{_workers(figure)} worker(s) per run. {sweep_text(figure, out)}",
                 threshold_text(figure, summaries, thr),
                 steps_to_a3c_final_text(figure, summaries, budget), resolution_text(summaries),
                 "",
                 figure_table(figure, summaries, thr, budget)]
    claims = ["", "Claims, each with a verdict written from the numbers above (kept when "
              "regenerated):"] if figure.claims else []
    for i, claim in enumerate(figure.claims, 1):
        cid = f"{figure.name}:{i}"
        claims.append(f"- {claim}. **Verdict:** {verdicts.get(cid, PENDING)} <!-- verdict:{cid} -->")
    return "\n".join(head + [""] + body + claims) + "\n"


def _flags(overrides: dict) -> str:
    """The method's launch.py flags. A method is over the paper's configuration (the runner
    passes ``--preset paper``), which only PTF-A3C's default differs from."""
    from experiments.runner import override_flags
    if overrides.get("algo") == "ptf-a3c" and "preset" not in overrides:
        overrides = {"preset": "paper", **overrides}
    return " ".join(override_flags(overrides)) or "defaults"


def _workers(figure: Figure) -> str:
    ws = sorted({int(o.get("workers", figure.workers)) for o in figure.methods.values()})
    return ", ".join(map(str, ws))


def _ranges(seeds: list[int]) -> str:
    if seeds and seeds == list(range(seeds[0], seeds[-1] + 1)):
        return f"{seeds[0]}–{seeds[-1]} ({len(seeds)})" if len(seeds) > 1 else str(seeds[0])
    return ", ".join(map(str, seeds))


SCALING_CLAIMS = ("Where the 2 cores saturate, and what more workers do to PTF-A3C",)


def scaling_section(out: Path, doc: Path = RESULTS_MD, image_dir: Path = IMAGE_DIR,
                    verdicts: dict | None = None) -> str:
    """The default task's study, then any other task's that has been run."""
    parts = [_scaling_task_section(out, doc, image_dir, verdicts or {}, scaling.TASKS[0])]
    for task in scaling.TASKS[1:]:
        if figure_dir(out, scaling.figure_name(task)).is_dir():
            parts.append(_scaling_task_section(out, doc, image_dir, None, task))
    return "\n".join(parts)


def _scaling_task_section(out: Path, doc: Path, image_dir: Path, verdicts: dict | None,
                          task: str) -> str:
    name = scaling.figure_name(task)
    base = figure_dir(out, name)
    workers = sorted({int(p.name.rsplit("-w", 1)[1]) for p in base.glob("*-w*")
                      if p.name.rsplit("-w", 1)[1].isdigit()})
    default = SCALING_DEFAULT + ("" if task == scaling.TASKS[0] else f" --task {task}")
    head = [f"## Scaling (`{name}`) — env steps/s and time to 90 % against workers", "",
            f"A3C and PTF-A3C on `{task}`, one run at a time. env steps/s = the slope of "
            "steps over wall time after the first 10 % of the steps (progress.csv); wall time "
            "to 90 % of the optimum from the run's start (includes start-up); option "
            "updates/s = the learner's `option_updates` counter / the run's wall time.",
            ""]
    if not workers:
        return "\n".join(head + [f"Regenerate: `{default} && python -m experiments "
                                  "report`", "", "_Not run yet._"]) + "\n"
    fig = scaling.scaling_figure(workers, task=task)
    budget = effective_budget(fig, out)
    command = sweep_command(sweeps(out, fig), budget, default)
    head.insert(-1, f"Regenerate: `{command} && python -m experiments report`")
    fig = scaling.scaling_figure(workers, budget, task=task)
    rows = scaling.measure(fig, out, budget)
    cores = max((r.get("cores", 0) for r in sweeps(out, fig)), default=0) or available_cores()
    scaling.write_csv(rows, out, name)
    image = plot_scaling(rows, cores, image_dir, task, name)
    body = head + [f"![{name}]({_link(image, doc)})",
                   "", f"Budget {budget:,} env steps. {sweep_text(fig, out)}", "",
                   scaling.table(rows, cores), "",
                   f"Saturation: {scaling.saturation_note(rows, cores)}.", ""]
    if verdicts is None:  # another task's study: the claims are read on the default task's
        return "\n".join(body) + "\n"
    return "\n".join(body + ["Reading of the study:"]
                     + [f"- {claim}. **Verdict:** {verdicts.get(f'scaling:{i}', PENDING)}"
                        f" <!-- verdict:scaling:{i} -->" for i, claim in
                        enumerate(SCALING_CLAIMS, 1)]) + "\n"


CONVENTIONS = f"""\
How to read the tables: each seed's learning curve (progress.csv: the mean discounted return
of the episodes that ended in each logging interval) is interpolated onto {GRID_POINTS + 1} equally spaced
env-step points from 0 to the budget. Bands and intervals are {_pct(CONFIDENCE)} percentile
bootstraps over seeds (scipy, 2000 resamples, fixed seed); IQM is the interquartile mean across
seeds (25 % trimmed each side; Agarwal et al. 2021). *Steps to threshold*: the first env step at
which the seed's curve, smoothed by a centred {SMOOTH_WINDOW}-point running mean, reaches the
threshold. The grid's spacing, 1/{GRID_POINTS} of the budget, is the row spacing of every run the
runner starts (`--log-every-steps`); runs logged by wall time have coarser rows, so each figure
states its rows' spacing and a crossing between two rows is a straight line between them; a
seed that never reaches it is **counted at the budget** (so that mean is a lower
bound) and *reached* says how many did. *AUC / budget*: the area under the unsmoothed curve over
[0, budget] divided by the budget (the mean return during training). *Final return*: the
curve's mean over the last {_pct(FINAL_FRACTION)} of the budget. The paper averages 20 seeds; our
default budgets and seed counts fit a 2-core machine (see each figure)."""


DIFFERENCES = """\
What differs from the paper's setting (docs/DESIGN.md and docs/PRESETS.md give each choice; the
sensitivity panel measures four):
- Seeds: the paper averages 20; the seed counts here are the ones each figure states (the
  budget of one 2-core machine), so the intervals are wide and a verdict on a small gap is weak.
- Workers: the paper's A3C runs 8 processes; every run here has 1 worker (+ the option learner
  for PTF and Deep-CAPS), so two runs share the 2 cores without competing. More workers on 2
  cores only make gradients staler and starve the option learner (scaling section).
- The option learner runs in its own process and learns as fast as it can, never blocking the
  workers (Alg. 1 l. 19–20 interleave one update per step); with 1 worker it makes about 0.7
  updates per transition here.
- Budgets: the paper's figures are not in its source, so their x-axes are unknown; the budgets
  are the ones each figure states (grid 300k steps, pinball 1M; reacher's is given there).
- Paper over authors' code where they part: λ = 1, ξ = 0.001, the plain max in U, t counted in
  finished episodes, option learning from 1,000 transitions (the authors': 10,000).
- Rewards as the paper's text (Sec. 5.2, 5.3): pinball's normalised reward, reacher's sparse
  +1 at the target."""


def suite_section(out: Path, figures) -> str:
    """The wall time of every sweep on this machine, per figure and in all."""
    lines = ["## The suite on this machine", "",
             "| figure | seeds | budget | sweeps | wall time |", "|---|---|---|---|---|"]
    total = 0.0
    entries = [(f.name, f) for f in figures] + [
        (scaling.figure_name(t), scaling.scaling_figure(task=t)) for t in scaling.TASKS]
    for name, fig in entries:
        records = sweeps(out, fig)
        if not records:
            lines.append(f"| {name} | – | – | not run yet | – |")
            continue
        wall = sum(r.get("wall_s", 0) for r in records)
        total += wall
        budget = effective_budget(fig, out)
        seeds = max((r.get("seeds", 0) for r in records if int(r["budget"]) == budget), default=0)
        lines.append(f"| {name} | {seeds} | {budget:,} | {len(records)} | {fmt_duration(wall)} |")
    lines += ["", f"In all: {fmt_duration(total)} of sweeps on {available_cores()} cores (runs "
              "shared between figures are counted once, in the sweep that ran them).", "",
              DIFFERENCES, ""]
    return "\n".join(lines)


def write_report(out: Path, path: Path = RESULTS_MD, figures=None,
                 image_dir: Path = IMAGE_DIR) -> Path:
    """Rewrite docs/RESULTS.md from the results folder (keeping written verdicts)."""
    verdicts = kept_verdicts(path)
    figures = figures or list(FIGURES.values())
    parts = ["# Results", "",
             "Generated by `python -m experiments report` from `experiments/results/`; do not "
             "edit by hand except the **Verdict** after each claim (kept when regenerated).", "",
             CONVENTIONS, "",
             "Reproduce one figure from a fresh clone: `python -m experiments run fig4 --seeds 10 "
             "&& python -m experiments plot fig4 && python -m experiments report` "
             "(an interrupted `run` resumes where it stopped).", "",
             suite_section(out, figures)]
    parts += [figure_section(f, out, verdicts, path, image_dir) for f in figures]
    parts.append(scaling_section(out, path, image_dir, verdicts))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(parts))
    return path

