"""The figures' PNGs: one panel per comparison, mean curve and 95 % bootstrap band per method."""
from __future__ import annotations

import dataclasses
import math
import textwrap
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only, no display
import matplotlib.pyplot as plt  # noqa: E402

from experiments.data import IMAGE_DIR, effective_budget, load_curves, load_progress  # noqa: E402
from experiments.figures import Figure  # noqa: E402
from experiments.stats import smooth, summarize  # noqa: E402

YLABEL = {"discounted_return": "average discounted return",
          "option_switch_frequency": "option switches per step",
          "success_rate": "success rate"}
#: Characters of a title line above one 4.6-inch panel at font size 10.
PANEL_CHARS = 50
#: One colour per method name, the same in every panel and figure.
PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
           "#7f7f7f", "#bcbd22", "#17becf"]


def method_colours(figure: Figure) -> dict[str, str]:
    fixed = {"A3C": PALETTE[0], "PTF-A3C": PALETTE[1], "PPO": PALETTE[2], "PTF-PPO": PALETTE[3],
             "Deep-CAPS": PALETTE[4]}
    rest = iter(c for c in PALETTE if c not in fixed.values())
    return {m: fixed.get(m) or next(rest, "#333333") for m in figure.methods}


def plot_figure(figure: Figure, out: Path, budget: int | None = None,
                image_dir: Path = IMAGE_DIR, summaries=None, metric: str | None = None) -> Path:
    """Draw the figure from its completed runs into ``image_dir/<figure>.png``; return the path.

    ``metric``: any progress.csv column (a diagnostic such as ``transfer_loss`` or ``beta``)
    instead of the figure's own, drawn into ``<figure>-<metric>.png``.
    """
    budget = effective_budget(figure, out, budget)
    name = figure.name
    if metric is not None and metric != figure.metric:
        name = f"{figure.name}-{metric}"
        figure = dataclasses.replace(figure, metric=metric, optimum=None)
        summaries = None
    if summaries is None:
        curves = load_curves(figure, out, budget)
        if metric is not None and not any(len(x) for by_seed in curves.values()
                                          for x, _ in by_seed.values()):
            known = sorted({k for by_seed in load_progress(figure, out, budget).values()
                            for p in by_seed.values() for k in p})
            raise ValueError(f"no completed run of {figure.name} logged {metric!r}; its "
                             f"progress columns: {', '.join(known) or 'none (no runs yet)'}")
        summaries, _ = summarize(curves, budget, figure.optimum,
                                 other_scale=figure.other_scale)
    colours = method_colours(figure)
    n = len(figure.panels)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 3.6), squeeze=False, sharey=True)
    for ax, (title, members) in zip(axes[0], figure.panels):
        for method in members:
            s = summaries.get(method)
            if s is None or not s.seeds:
                ax.plot([], [], color=colours[method], label=f"{method} (no runs)")
                continue
            x = s.grid
            mean = smooth(s.mean)
            ax.plot(x, mean, color=colours[method], lw=1.6, label=f"{method} (n={len(s.seeds)})")
            if len(s.seeds) > 1:
                ax.fill_between(x, smooth(s.low), smooth(s.high), color=colours[method],
                                alpha=0.2, lw=0)
        if figure.optimum is not None and figure.metric == "discounted_return":
            ax.axhline(figure.optimum, color="k", ls="--", lw=1, label=f"optimum {figure.optimum}")
        ax.set_title(_wrap(title, PANEL_CHARS), fontsize=10)
        ax.set_xlabel("env steps")
        ax.set_xlim(0, budget)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    axes[0][0].set_ylabel(YLABEL.get(figure.metric, figure.metric))
    fig.suptitle(_wrap(f"{figure.paper if figure.paper != 'extra' else figure.name}: "
                       f"{figure.title}", PANEL_CHARS * n), fontsize=10)
    fig.tight_layout()
    image_dir = Path(image_dir)
    image_dir.mkdir(parents=True, exist_ok=True)
    path = image_dir / f"{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _wrap(text: str, width: int) -> str:
    """A title broken into lines that fit above its panels (long ones ran into each other)."""
    return "\n".join(textwrap.wrap(text, width)) or text


def plot_scaling(rows: list[dict], cores: int, image_dir: Path = IMAGE_DIR,
                 task: str = "grid-gprime", name: str = "scaling") -> Path:
    """Env steps/s, wall time to the threshold and option updates/s against workers."""
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    methods = sorted({r["method"] for r in rows})
    colours = {"A3C": PALETTE[0], "PTF-A3C": PALETTE[1]}
    for m in methods:
        rs = sorted((r for r in rows if r["method"] == m), key=lambda r: r["workers"])
        w = [r["workers"] for r in rs]
        c = colours.get(m, PALETTE[5])
        axes[0].plot(w, [r["sps"] for r in rs], "o-", color=c, label=m)
        axes[1].plot(w, [r["wall_to_threshold"] if math.isfinite(r["wall_to_threshold"])
                         else math.nan for r in rs], "o-", color=c, label=m)
        if any(math.isfinite(r["option_updates_per_s"]) for r in rs):
            axes[2].plot(w, [r["option_updates_per_s"] for r in rs], "o-", color=c, label=m)
    for ax, label in zip(axes, ("env steps / s (after warm-up)", "wall s to 90 % of optimum",
                                "option-learner updates / s")):
        ax.set_xlabel("workers per run")
        ax.set_ylabel(label)
        ax.set_xscale("log", base=2)
        counts = sorted({r["workers"] for r in rows})
        ax.set_xticks(counts, [str(c) for c in counts])
        ax.axvline(cores, color="k", ls=":", lw=1)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    axes[0].text(cores, axes[0].get_ylim()[1], f" {cores} cores", va="top", fontsize=8)
    fig.suptitle(f"Scaling on {task} (one run at a time)", fontsize=10)
    fig.tight_layout()
    image_dir = Path(image_dir)
    image_dir.mkdir(parents=True, exist_ok=True)
    path = image_dir / f"{name}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
