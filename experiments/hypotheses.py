"""The table of docs/TRANSFER.md: each hypothesis run's AUC and final value, per seed.

  python -m experiments.hypotheses h-pinball-g h-pinball-gprime [--seeds 1] [--metric success_rate]

Reads the completed runs of the h-* figures (experiments/figures.py, ``HYPOTHESES``) and prints,
for every method, the AUC over the budget and the final value (mean of the last 10 %) of the
success rate and of the discounted return, per seed, as a markdown table.
"""
from __future__ import annotations

import argparse
import math

from experiments.data import DEFAULT_OUT, load_curves
from experiments.figures import get_figure
from experiments.stats import auc, final_value, resample, step_grid

METRICS = ("success_rate", "discounted_return")


def rows(figure_name: str, seeds: list[int] | None = None, out=DEFAULT_OUT) -> list[dict]:
    """One row per (method, seed): AUC and final of each metric over the figure's budget."""
    figure = get_figure(figure_name)
    grid = step_grid(figure.budget)
    table: dict[tuple[str, int], dict] = {}
    for metric in METRICS:
        for method, by_seed in load_curves(figure, out, figure.budget, metric).items():
            for seed, (x, y) in by_seed.items():
                if seeds and seed not in seeds:
                    continue
                r = table.setdefault((method, seed), {"method": method, "seed": seed})
                if len(x) == 0:
                    r[metric] = (math.nan, math.nan)
                    continue
                c = resample(x, y, grid)
                r[metric] = (auc(grid, c, figure.budget), final_value(grid, c, figure.budget))
    return list(table.values())


def markdown(figure_name: str, seeds: list[int] | None = None) -> str:
    lines = [f"`{figure_name}` | seed | success AUC | success final | disc. AUC | disc. final",
             "|---|---|---|---|---|---|"]
    lines[0] = "| " + lines[0] + " |"
    for r in rows(figure_name, seeds):
        cells = [f"{v:.3f}" for m in METRICS for v in r.get(m, (math.nan, math.nan))]
        lines.append(f"| {r['method']} | {r['seed']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiments.hypotheses", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("figures", nargs="+", help="h-* figure names")
    p.add_argument("--seeds", type=int, nargs="+", help="only these seeds")
    args = p.parse_args(argv)
    for name in args.figures:
        print(markdown(name, args.seeds))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
