#!/usr/bin/env python3
"""Regenerate the shipped source policies (docs/SOURCES.md) with this project's own A3C.

  python sources/train.py                      # all 11 source tasks + the imperfect grid ones
  python sources/train.py grid-G1 pinball-G2   # just these

Each task is trained by ``launch.py --algo a3c`` with the settings in RECIPES, then measured
(grid: greedy from every free cell; pinball and reacher: sampled episodes from the task's
start distribution) and copied to ``sources/<task>.pt`` only if it meets the bar (``BAR``). For the
grid, policy snapshots taken during training give the "imperfect" sources of the paper's
Figure 6: the earliest snapshot reaching its goal from 40–70 % of the free cells, copied to
``sources/imperfect/<task>.pt``. The table of measured success rates goes to
``docs/SOURCES.md``.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

import envs  # noqa: E402,F401
from a3c_ptf.config import Config  # noqa: E402
from a3c_ptf.sources import load_source  # noqa: E402
from envs.gridworld import free_cells  # noqa: E402
from envs.tasks import SOURCE_TASKS, get_task  # noqa: E402
from workers.evaluator import evaluate  # noqa: E402
from workers.supervisor import train  # noqa: E402

#: The success a shipped source must reach per domain, and how each source is trained (flags of launch.py).
BAR = {"grid": 0.95, "pinball": 0.90, "reacher": 0.80}
RECIPES = {
    "grid": dict(total_steps=1_000_000, policy_snapshot_every=10_000),
    "pinball": dict(total_steps=1_000_000, policy_snapshot_every=50_000),
    "reacher": dict(total_steps=3_000_000, policy_snapshot_every=150_000),
}
#: Per-task changes to the domain's recipe. G4's goal room is reached from the room to its left
#: only by a detour through the corridor above; with the paper's entropy bonus (1e-4) A3C settles
#: for the other 84 % of the cells, so its source is trained with more exploration.
#: The continuous sources get a larger entropy bonus too: with 1e-4 the Gaussian's σ collapses
#: (pinball-G2's median σ was 0.06, reacher's sources sat at the 1e-5 floor), and the transfer's
#: cross-entropy then pulls the agent's σ down to the source's, where its gradient grows as
#: 1/σ² (docs/TRANSFER.md). Pinball's rewards are small (a discounted return of ~0.3), so 0.01
#: swamps them (pinball-G2: 55 % success after 1M steps), and on reacher too (R1: 52 % after
#: 3M steps); 1e-3 does not.
TASK_RECIPES = {"grid-G4": dict(entropy_coef=0.01, total_steps=1_500_000),
                **{t: dict(entropy_coef=1e-3) for t in
                   ("pinball-G2", "pinball-G3", "reacher-R1", "reacher-R4")},
                # R2 and R3 came out bang-bang with 1e-3 alone (the mean saturated at ±1, σ up
                # to 13.5 there: its clipped action ±1 at random); π's σ is bounded by 1, the
                # half-width of the action box, so the gradient keeps reaching it.
                **{t: dict(entropy_coef=1e-3, std_max=1.0) for t in ("reacher-R2", "reacher-R3")}}
EPISODES = {"pinball": 100, "reacher": 50}
#: A Gaussian source is degenerate where its σ collapsed (the cross-entropy's gradient grows as
#: 1/σ², and its applicability mask is almost never 1) or sits far above 1 (actions are clipped
#: into [-1, 1], so it acts ±1 at random there): min σ below the first, median above the second.
STD_BOUNDS = (1e-3, 1.0)
IMPERFECT = (0.40, 0.70)


def measure(path: Path, task_name: str, seed: int = 12345, layout: str | None = None) -> float:
    """The success rate of a source file on its own task (grid: on ``layout`` if given)."""
    task = get_task(task_name)
    env = task.make()
    policy = load_source(path, env)
    if task.domain == "grid":
        goal = tuple(task.kwargs["goal"])
        layout = layout or task.kwargs["layout"]
        cells = [c for c in free_cells(layout) if c != goal]
        # Reset options are not part of the env API, so each start gets its own env.
        ok = 0
        for cell in cells:
            e = task.make(start=cell, layout=layout)
            ok += evaluate(policy, e, 1, seed=seed)["success"]
        return ok / len(cells)
    return evaluate(policy, env, EPISODES[task.domain], greedy=False, seed=seed)["success"]


def action_std(path: Path, task_name: str, seed: int = 12345) -> dict | None:
    """Min and median of a Gaussian source's σ over the states of its own sampled episodes."""
    task = get_task(task_name)
    if task.domain == "grid":
        return None
    env = task.make()
    policy = load_source(path, env)
    stds = []

    class Recorder:  # sampled episodes: evaluate() calls act(), never greedy()
        def act(self, obs, generator):
            stds.append(policy.dist_params(torch.as_tensor(obs, dtype=torch.float32)[None])[1][0])
            return policy.act(obs, generator)

    evaluate(Recorder(), env, EPISODES[task.domain] // 5, greedy=False, seed=seed)
    s = torch.cat(stds)
    return {"min": float(s.min()), "median": float(s.median())}


def degenerate(std: dict | None) -> bool:
    """Whether a source's σ (``action_std``'s min / median; None: discrete) is outside STD_BOUNDS."""
    return std is not None and (std["min"] < STD_BOUNDS[0] or std["median"] > STD_BOUNDS[1])


def train_one(task_name: str, logdir: Path, seed: int, workers: int) -> dict:
    domain = get_task(task_name).domain
    recipe = {**RECIPES[domain], **TASK_RECIPES.get(task_name, {})}
    config = Config(algo="a3c", task=task_name, workers=workers, seed=seed, logdir=str(logdir),
                    run_name=task_name, checkpoint_every=1e9, log_every=30.0, **recipe)
    flags = " ".join(f"--{k.replace('_', '-')} {v}" for k, v in recipe.items())
    command = (f"python launch.py --algo a3c --task {task_name} --workers {workers} "
               f"--seed {seed} {flags}")
    run_dir = logdir / task_name
    if run_dir.exists():
        shutil.rmtree(run_dir)
    t0 = time.time()
    status = train(config)
    if status != 0:
        raise SystemExit(f"training {task_name} failed with status {status}")
    row = {"task": task_name, "command": command, "wall_s": round(time.time() - t0)}
    snaps = sorted((run_dir / "snapshots").glob("policy_*.pt"),
                   key=lambda p: int(p.stem.split("_")[1]))
    rates: dict[Path, float] = {}
    stds: dict[Path, dict | None] = {}

    def rate(path: Path) -> float:
        if path not in rates:
            rates[path] = measure(path, task_name)
        return rates[path]

    def std(path: Path) -> dict | None:
        if path not in stds:
            stds[path] = action_std(path, task_name)
        return stds[path]

    # A3C's Gaussian policies can collapse late in a run (σ → 0 at a saturated mean), so the
    # shipped policy is the final one if it meets the bar and is not degenerate, else the latest
    # snapshot that is; failing that, the latest that meets the bar, else the best.
    candidates = [run_dir / "policy.pt", *reversed(snaps)]
    chosen = next((p for p in candidates if rate(p) >= BAR[domain]
                   and not degenerate(std(p))), None) or \
        next((p for p in candidates if rate(p) >= BAR[domain]), None)
    if chosen is None:
        chosen = max(rates, key=rates.get)
    row["success"] = rates[chosen]
    row["from"] = "final policy" if chosen.name == "policy.pt" else \
        f"snapshot at {int(chosen.stem.split('_')[1]):,} steps"
    row["std"] = std(chosen)
    if row["success"] >= BAR[domain]:
        shutil.copy(chosen, ROOT / "sources" / f"{task_name}.pt")
        row["shipped"] = True
    if domain == "grid":
        for snap in snaps:
            if IMPERFECT[0] <= rate(snap) <= IMPERFECT[1]:
                (ROOT / "sources" / "imperfect").mkdir(exist_ok=True)
                shutil.copy(snap, ROOT / "sources" / "imperfect" / f"{task_name}.pt")
                row["imperfect"] = {"steps": int(snap.stem.split("_")[1]), "success": rate(snap)}
                break
    return row


TABLE = ROOT / "docs" / "SOURCES.md"


def read_table() -> dict:
    """The rows stored in docs/SOURCES.md, by task."""
    text = TABLE.read_text() if TABLE.exists() else ""
    return json.loads(text.split("<!--data:")[1].split("-->")[0]) if "<!--data:" in text else {}


def write_table(rows: list[dict]) -> None:
    path = TABLE
    old = read_table()
    old.update({r["task"]: r for r in rows})
    lines = ["# Source policies", "",
             "Trained by this project's A3C (`python sources/train.py`); success is measured by "
             "`sources/train.py` itself: grid = greedy from every free cell but the goal; pinball "
             "and reacher = sampled episodes from the task's start (100 and 50). The bar a shipped "
             "source must meet: grid ≥ 95 %, pinball ≥ 90 %, reacher ≥ 80 %.", "",
             "σ: the Gaussian's standard deviation over the states of 20 (reacher: 10) sampled episodes, "
             "min and median over states and action dimensions. A σ far above 1 comes with a "
             "saturated mean (|μ| = 1): the clipped action is ±1 at random on that dimension "
             "(reacher-R2 and R3 are bang-bang in this way; docs/TRANSFER.md).", "",
             "| source | success | σ min / median | shipped policy | imperfect snapshot (steps, success) | wall time | command |",
             "|---|---|---|---|---|---|---|"]
    for name in [t for d in SOURCE_TASKS.values() for t in d]:
        r = old.get(name)
        if r is None:
            lines.append(f"| {name} | not trained yet | | | | | |")
            continue
        imp = r.get("imperfect")
        imp_s = f"{imp['steps']:,} steps, {imp['success']:.1%}" if imp else "—"
        std = r.get("std")
        std_s = f"{std['min']:.3g} / {std['median']:.3g}" if std else "—"
        lines.append(f"| {name} | {r['success']:.1%}{'' if r.get('shipped') else ' (below the bar, not shipped)'} "
                     f"| {std_s} | {r.get('from', '')} | {imp_s} | {r['wall_s']} s | `{r['command']}` |")
    lines += ["", f"<!--data:{json.dumps(old)}-->", ""]
    path.write_text("\n".join(lines))


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("tasks", nargs="*", help="source tasks (default: all 11)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--logdir", default=str(ROOT / "runs" / "sources"))
    p.add_argument("--measure-on", metavar="LAYOUT", choices=("W", "W_prime"),
                   help="train nothing: print the shipped grid sources' success with their own "
                        "goals on this map (W_prime: how much of them fig5 can use)")
    p.add_argument("--std-only", action="store_true",
                   help="train nothing: measure the shipped continuous sources' σ (min / median) "
                        "and write it into docs/SOURCES.md")
    ns = p.parse_args()
    torch.set_num_threads(1)
    names = ns.tasks or [t for d in SOURCE_TASKS.values() for t in d]
    if ns.std_only:
        table = read_table()
        rows = [{**table[n], "std": action_std(ROOT / "sources" / f"{n}.pt", n)}
                for n in names if n in table and get_task(n).domain != "grid"]
        for row in rows:
            print(f"{row['task']}: σ min {row['std']['min']:.3g}, median {row['std']['median']:.3g}")
        write_table(rows)
        return 0
    if ns.measure_on:
        for name in (n for n in names if get_task(n).domain == "grid"):
            rate = measure(ROOT / "sources" / f"{name}.pt", name, layout=ns.measure_on)
            print(f"{name} on {ns.measure_on}: success {rate:.1%}", flush=True)
        return 0
    rows = []
    for name in names:
        get_task(name)
        row = train_one(name, Path(ns.logdir), ns.seed, ns.workers)
        print(f"{name}: success {row['success']:.1%} in {row['wall_s']} s"
              f"{'' if row.get('shipped') else '  (below the bar: not shipped)'}", flush=True)
        rows.append(row)
        write_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
