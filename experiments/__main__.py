"""Command line: ``python -m experiments {list, run, plot, report, scaling}``.

  python -m experiments list
  python -m experiments run fig4 --seeds 10 [--budget N] [--jobs J] [--workers-per-run W]
  python -m experiments plot fig4
  python -m experiments report
  python -m experiments scaling --workers 1 2 4 8
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import signal
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # the runs' reacher renders headless

from experiments.data import DEFAULT_OUT, completed, effective_budget  # noqa: E402
from experiments.figures import FIGURES, get_figure  # noqa: E402


def _figures(names: list[str]):
    if names == ["all"]:
        return list(FIGURES.values())
    return [get_figure(n) for n in names]


def _restrict(figure, methods: list[str] | None):
    """The figure with only ``methods`` (and the panels they complete), for a partial sweep."""
    if not methods:
        return figure
    unknown = [m for m in methods if m not in figure.methods]
    if unknown:
        raise SystemExit(f"error: {figure.name} has no method {', '.join(unknown)}; "
                         f"allowed: {', '.join(figure.methods)}")
    return dataclasses.replace(
        figure, methods={m: figure.methods[m] for m in methods},
        panels=tuple(p for p in figure.panels if all(m in methods for m in p[1])))


def _positive(text: str) -> int:
    value = int(text.replace("_", "").replace(",", ""))
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer (got {text})")
    return value


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    def common(sp):
        sp.add_argument("--out", type=Path, default=DEFAULT_OUT,
                        help="results folder (default: experiments/results)")

    sp = sub.add_parser("list", help="the figures, their methods, budgets and progress")
    common(sp)

    def runner_flags(sp):
        sp.add_argument("--budget", type=_positive, help="env steps per run (default: the "
                        "figure's)")
        sp.add_argument("--seeds", type=_positive, help="seeds 1..N (default: the figure's)")
        sp.add_argument("--first-seed", type=_positive, default=1, help="start at this seed, "
                        "to split one sweep across runners or machines (default 1)")
        sp.add_argument("--jobs", type=_positive, help="most runs at once (default: as many as "
                        "fit the cores); never more processes than cores")
        sp.add_argument("--cores", type=_positive, help="cores to use (default and most: all "
                        "this process may use)")
        sp.add_argument("--log-every", type=float, default=2.0, help="seconds between "
                        "progress.csv rows (default 2)")
        sp.add_argument("--checkpoint-every", type=float, default=60.0, help="seconds between "
                        "checkpoints, for resuming (default 60)")
        sp.add_argument("--restart", action="store_true", help="start interrupted runs again "
                        "instead of resuming them from their checkpoint")
        sp.add_argument("--dry-run", action="store_true", help="print what would run")
        common(sp)

    sp = sub.add_parser("run", help="run (or resume) a figure's sweep")
    sp.add_argument("figures", nargs="+", help="figure names (see list) or 'all'")
    sp.add_argument("--methods", nargs="+", metavar="NAME", help="run only these methods of "
                    "the figure (e.g. A3C PTF-A3C)")
    sp.add_argument("--workers-per-run", type=_positive, help="actor workers per run "
                    "(default: the figure's, 1)")
    runner_flags(sp)

    sp = sub.add_parser("plot", help="draw docs/images/results/<figure>.png")
    sp.add_argument("figures", nargs="+", help="figure names or 'all'")
    sp.add_argument("--budget", type=_positive, help="analyse this budget (default: the last "
                    "sweep's)")
    sp.add_argument("--metric", metavar="NAME", help="plot this progress.csv column instead of "
                    "the figure's curve, e.g. transfer_loss, beta, f, epsilon, q_loss, "
                    "grad_norm (into docs/images/results/<figure>-<NAME>.png)")
    common(sp)

    sp = sub.add_parser("report", help="write docs/RESULTS.md (tables, images, verdicts)")
    sp.add_argument("--path", type=Path, help="where to write (default docs/RESULTS.md)")
    common(sp)

    sp = sub.add_parser("scaling", help="steps/s and time to 90 %% against workers (A3C, "
                        "PTF-A3C on grid-gprime or grid-g), one run at a time")
    sp.add_argument("--workers", type=_positive, nargs="+", default=[1, 2, 4, 8])
    sp.add_argument("--task", choices=("grid-gprime", "grid-g"), default="grid-gprime",
                    help="the grid task (default grid-gprime; grid-g goes to results/scaling-grid-g)")
    runner_flags(sp)
    return p


def cmd_list(args) -> int:
    for f in FIGURES.values():
        budget = effective_budget(f, args.out)
        done = sum(len(v) for v in completed(f, args.out, budget).values())
        print(f"{f.name:12s} {f.paper:10s} {f.task:20s} budget {f.budget:>9,}  seeds {f.seeds:>2}"
              f"  workers {f.workers}  done {done}/{f.seeds * len(f.methods)}")
        print(f"{'':12s} methods: {', '.join(f.methods)}")
        print(f"{'':12s} panels:  {' | '.join(t for t, _ in f.panels)}")
    return 0


def _status(reports) -> int:
    if any(r.count("interrupted") for r in reports):
        return 130
    return 0 if all(r.ok for r in reports) else 1


def _command() -> str:
    """The command line as typed, quoted (a method name may have spaces), for the sweep record."""
    return "python -m experiments " + shlex.join(sys.argv[1:])


def cmd_run(args) -> int:
    from experiments.runner import run_figure

    command = _command()
    reports = []
    for whole in _figures(args.figures):
        f = _restrict(whole, args.methods)
        r = run_figure(f, args.out, args.seeds, args.budget, args.workers_per_run, args.jobs,
                       args.cores, args.log_every, args.checkpoint_every, args.restart,
                       args.dry_run, command=command, first_seed=args.first_seed, whole=whole)
        reports.append(r)
        if r.count("interrupted"):
            break
    return _status(reports)


def cmd_plot(args) -> int:
    from experiments.plots import plot_figure

    for f in _figures(args.figures):
        print(plot_figure(f, args.out, args.budget, metric=args.metric))
    return 0


def cmd_report(args) -> int:
    from experiments.report import RESULTS_MD, write_report

    print(write_report(args.out, args.path or RESULTS_MD))
    return 0


def cmd_scaling(args) -> int:
    from experiments import scaling
    from experiments.plots import plot_scaling
    from experiments.runner import run_figure

    fig = scaling.scaling_figure(args.workers, args.budget or scaling.BUDGET["grid"],
                                 args.seeds or 1, args.task)
    command = _command()
    r = run_figure(fig, args.out, fig.seeds, fig.budget, None, 1, args.cores, args.log_every,
                   args.checkpoint_every, args.restart, args.dry_run, command=command,
                   first_seed=args.first_seed)
    if not args.dry_run:
        rows = scaling.measure(fig, args.out, fig.budget)
        cores = r.record.get("cores") or args.cores
        scaling.write_csv(rows, args.out, fig.name)
        print(scaling.table(rows, cores))
        print(f"saturation: {scaling.saturation_note(rows, cores)}")
        print(plot_scaling(rows, cores, task=fig.task, name=fig.name))
    return _status([r])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command in ("run", "scaling"):
        # Started in the background (nohup, `&`), SIGINT may arrive ignored: make `kill -INT`
        # stop a sweep cleanly (the runs checkpoint) as Ctrl-C does.
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return {"list": cmd_list, "run": cmd_run, "plot": cmd_plot, "report": cmd_report,
                "scaling": cmd_scaling}[args.command](args)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
