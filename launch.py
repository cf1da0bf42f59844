#!/usr/bin/env python3
"""Train A3C / PTF-A3C (and the paper's baselines) on the PTF domains, or evaluate a policy.

  python launch.py --workers 2 --env pinball                 # PTF-A3C on pinball-gprime
  python launch.py --algo a3c --task grid-G1 --total-steps 30000
  python launch.py --resume runs/grid-G1__a3c__1__1765500000 # continue a run
  python launch.py --evaluate default --task grid-G1 --episodes 100
  tensorboard --logdir runs
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import fields

from a3c_ptf.config import Config, config_fields

GROUPS = {"run": "the run", "a3c": "A3C (paper Alg. 1, Table 2)",
          "ptf": "PTF (paper Sec. 4, Table 4)", "ppo": "PPO (paper Table 3)",
          "caps": "Deep-CAPS (paper Table 1)"}


def _bool(text: str) -> bool:
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _count(text: str) -> int:
    """An integer, also written ``10**9``, ``1e9`` or ``1_000_000`` (step budgets are big)."""
    t = text.strip().replace("_", "")
    try:
        if "**" in t:
            base, exp = (int(x) for x in t.split("**"))
            if not 0 <= exp <= 64:  # a typo like 10**99999 should not hang the parser
                raise ValueError
            value = base ** exp
        elif any(c in t for c in ".eE"):
            f = float(t)
            if not f.is_integer():
                raise ValueError
            value = int(f)
        else:
            value = int(t)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"expected an integer such as 42, 1e6 or 10**9, "
                                         f"got {text!r}") from None
    return value


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line and the way to help, not the whole usage block
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    groups = {k: p.add_argument_group(v) for k, v in GROUPS.items()}
    for name, default, type_, meta in config_fields():
        flag = "--" + name.replace("_", "-")
        kw = {"help": f"{meta['help']} (default: {default})", "default": argparse.SUPPRESS}
        if "choices" in meta:
            kw["choices"] = meta["choices"]
        if "nargs" in meta:
            kw["nargs"] = meta["nargs"]
            kw["metavar"] = "FILE"
        if isinstance(default, bool):
            kw.update(type=_bool, nargs="?", const=True, metavar="BOOL")
        elif isinstance(default, int):
            kw["type"] = _count
        elif isinstance(default, float):
            kw["type"] = float
        groups[meta["group"]].add_argument(flag, **kw)
    g = p.add_argument_group("resume and evaluate")
    g.add_argument("--resume", metavar="RUN_DIR", help="continue a run from its last complete "
                   "checkpoint (its counters and TensorBoard curves go on)")
    g.add_argument("--evaluate", metavar="PATH|default", help="run greedy episodes of a "
                   "checkpoint, a source-policy file, or 'default' (the shipped source of --task)")
    g.add_argument("--episodes", type=int, default=100, help="episodes for --evaluate "
                   "(default: 100)")
    g.add_argument("--sample", action="store_true", help="--evaluate with sampled instead of "
                   "greedy actions")
    g.add_argument("--record", metavar="OUT.gif", help="--evaluate also writes the episodes as "
                   "an animated GIF, from the env's own render")
    return p


def config_from_args(ns: argparse.Namespace, base: Config | None = None) -> Config:
    """Explicitly given flags override ``base`` (a resumed run's config) or the defaults."""
    given = {f.name: getattr(ns, f.name) for f in fields(Config) if hasattr(ns, f.name)}
    if given.get("serial"):
        given.setdefault("workers", 1)  # a serial run has one worker; the default is per core
    if base is None:
        from a3c_ptf.presets import resolve

        return resolve(given)
    return Config.from_dict({**base.to_dict(), **given})


def main(argv: list[str] | None = None) -> int:
    ns = build_parser().parse_args(argv)
    try:
        return _run(ns)
    except ValueError as e:  # bad input: one line saying what is wrong and what is allowed
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # Ctrl-C before the supervisor took over: nothing to save yet
        print("interrupted", file=sys.stderr)
        return 130


def _run(ns: argparse.Namespace) -> int:
    """Evaluate, or train (a new run or a resumed one); ValueError for bad input."""
    if ns.evaluate is not None:
        from workers.evaluator import evaluate_command

        return evaluate_command(ns.evaluate, config_from_args(ns), ns.episodes, ns.sample,
                                ns.record)
    if ns.record is not None:
        raise ValueError("--record goes with --evaluate PATH|default (it records evaluation "
                         "episodes)")
    base = None
    if ns.resume is not None:
        from a3c_ptf.checkpoint import load_checkpoint

        checkpoint, _ = load_checkpoint(ns.resume)
        base = Config.from_dict(checkpoint["config"])
    config = config_from_args(ns, base)
    config.validate()
    if ns.resume is None:  # here, before torch is even imported: a typo fails at once
        config.check_run_folder()
    if config.backend == "ray":
        from cluster.backend import train_ray

        return train_ray(config, resume=ns.resume)
    from workers.resources import check_processes

    check_processes(config)  # also in the supervisor; here it comes before torch's import
    from workers.process_start import start_context, start_server, stop_server

    # The children's forkserver imports torch and their modules while this process does too
    # (a --serial run has no children).
    if not config.serial:
        start_server(start_context(compiles=config.uses_options))
    try:
        from workers.supervisor import train

        return train(config, resume=ns.resume)
    except (ValueError, KeyboardInterrupt):  # refused before any child: do not wait for the
        stop_server()                          # server's preload to end
        raise


if __name__ == "__main__":
    sys.exit(main())
