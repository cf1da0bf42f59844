"""Worked example of --env-kwargs: transfer between two gravities of Pendulum-v1.

  python -m experiments.pendulum_gravity run   [--budget N] [--seeds N] [--source-budget N]
  python -m experiments.pendulum_gravity plot

``run`` trains a source policy with this project's A3C on Pendulum-v1 with g = 5 (its
``policy.pt``), then A3C and PTF-A3C (that one source) on the standard g = 10, seeds 1..N,
every run a ``launch.py`` command; finished runs are skipped. ``plot`` draws the mean
discounted-return curves with their per-seed range and prints the final returns.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from experiments.stats import curve, final_value, read_progress, resample, smooth, step_grid

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "results" / "pendulum_gravity"
IMAGE = ROOT / "docs" / "images" / "results" / "pendulum_gravity.png"
SOURCE_G, TARGET_G = 5.0, 10.0
# The README's faster CartPole setting; on Pendulum the defaults (lr 3e-4, entropy 1e-4) barely
# move in these budgets. Both methods get the same ones.
COMMON = ["--env", "Pendulum-v1", "--workers", "2", "--lr", "1e-3", "--entropy-coef", "0.01",
          "--log-every", "5", "--logdir", str(OUT)]


def _kwargs(g: float) -> list[str]:
    return ["--env-kwargs", json.dumps({"g": g})]


def _reached(name: str) -> int:
    """Env steps a run has logged (0 if none): a run launched with a larger budget and stopped
    early counts for any budget it reached, since nothing in a run depends on its budget."""
    progress = OUT / name / "progress.csv"
    if not progress.exists() or not (OUT / name / "policy.pt").exists():
        return 0
    steps = read_progress(progress).get("env_steps")
    return int(steps.max()) if steps is not None and len(steps) else 0


def _launch(name: str, args: list[str], budget: int) -> None:
    if _reached(name) >= budget:
        print(f"{name}: has {_reached(name):,} steps, skipped", flush=True)
        return
    if (OUT / name).exists():
        args = ["--resume", str(OUT / name), "--total-steps", str(budget)]
    print(f"{name}: python launch.py {' '.join(args)}", flush=True)
    subprocess.run([sys.executable, str(ROOT / "launch.py"), *args, "--run-name", name],
                   check=True, stdout=subprocess.DEVNULL)


def run(budget: int, seeds: int, source_budget: int) -> None:
    _launch("source-g5", ["--algo", "a3c", *COMMON, *_kwargs(SOURCE_G),
                          "--total-steps", str(source_budget), "--seed", "1", "--log-every", "10"],
            source_budget)
    source = str(OUT / "source-g5" / "policy.pt")
    for seed in range(1, seeds + 1):
        for algo in ("a3c", "ptf-a3c"):
            extra = ["--sources", source] if algo == "ptf-a3c" else []
            _launch(f"{algo}-g10-s{seed}", ["--algo", algo, *COMMON, *_kwargs(TARGET_G),
                                            "--total-steps", str(budget), "--seed", str(seed),
                                            *extra], budget)


def plot() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {algo: sorted(OUT.glob(f"{algo}-g10-s*/progress.csv")) for algo in ("a3c", "ptf-a3c")}
    budget = min(read_progress(p)["env_steps"].max() for ps in runs.values() for p in ps)
    grid = step_grid(budget)
    fig, ax = plt.subplots(figsize=(6, 3.6))
    for algo, paths in runs.items():
        curves = np.array([smooth(resample(*curve(read_progress(p)), grid)) for p in paths])
        finals = [final_value(*curve(read_progress(p)), budget) for p in paths]
        label = {"a3c": "A3C", "ptf-a3c": "PTF-A3C (source: g = 5)"}[algo]
        ax.plot(grid, curves.mean(0), label=f"{label}, {len(paths)} seeds")
        ax.fill_between(grid, curves.min(0), curves.max(0), alpha=0.2)
        print(f"{label}: final discounted return (last 10 % of {int(budget):,} steps) "
              f"mean {np.mean(finals):.1f}, per seed {', '.join(f'{v:.1f}' for v in finals)}")
    src = curve(read_progress(OUT / "source-g5" / "progress.csv"))
    print(f"source on g = 5: final discounted return {final_value(*src, src[0].max()):.1f} "
          f"after {int(src[0].max()):,} steps")
    ax.set_xlabel("env steps")
    ax.set_ylabel("discounted return")
    ax.set_title("Pendulum-v1, g = 10 (mean and range over seeds)")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    IMAGE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(IMAGE, dpi=100)
    print(f"wrote {IMAGE.relative_to(ROOT)}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("command", choices=("run", "plot"))
    p.add_argument("--budget", type=int, default=400_000, help="env steps per target run")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--source-budget", type=int, default=1_000_000)
    a = p.parse_args(argv)
    if a.command == "run":
        run(a.budget, a.seeds, a.source_budget)
    else:
        plot()
    return 0


if __name__ == "__main__":
    sys.exit(main())
