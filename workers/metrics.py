"""The supervisor's board: children's messages in, TensorBoard tags, a CSV and a progress line out.

One writer for the whole run (CleanRL-style tag names, README "Using it"). Every ``log_every``
seconds, or every ``log_every_steps`` env steps of all workers together, the means of what
arrived since the last point are written at the current global env step, a row goes to
``progress.csv`` (what the experiment runner reads), and one line is printed.

Each progress row keeps the run's diagnostics beside its curve (the loss terms, the transfer
weight's parts, the option learner's state), so a figure's verdict can be re-read from the
stored runs alone: ``python -m experiments plot FIG --metric NAME`` plots any column.
"""
from __future__ import annotations

import csv
import queue
import time
from collections import deque
from pathlib import Path

import numpy as np

from a3c_ptf.config import Config
from a3c_ptf.contract import Counter, Kind
from workers.disk import CsvAppender, SafeSummaryWriter, WriteFailures
from workers.hparams import write_hparams

#: The learning curve's columns (the experiment runner's; unchanged across versions).
CURVE_FIELDS = ("env_steps", "wall_s", "episodes", "discounted_return", "episodic_return",
                "episodic_length", "success_rate", "sps", "option_switch_frequency")
#: Diagnostics: the workers' loss terms (means over the row's updates) ...
LOSS_FIELDS = ("policy_loss", "value_loss", "entropy", "transfer_loss", "grad_norm", "pg_grad_norm",
               "approx_kl", "clipfrac", "f", "beta", "transfer_weight", "epsilon",
               "action_std", "mean_saturation", "transfer_gate_open", "option_value",
               "option_value_spread", "value", "executed_share")
#: ... and the option learner's (means over the row; the counters as they stand).
OPTION_FIELDS = ("q_loss", "termination_loss", "updates_per_s", "updates_per_transition",
                 "queue_backlog", "batches_dropped", "transitions_received")
#: Older name, kept for callers that only need the curve.
CSV_FIELDS = CURVE_FIELDS
#: TensorBoard tags of the workers' loss terms (the rest go under ``losses/``).
LOSS_TAGS = {"policy_loss": "losses/policy_loss", "value_loss": "losses/value_loss",
             "entropy": "losses/entropy", "transfer_loss": "losses/transfer_loss",
             "grad_norm": "losses/grad_norm", "pg_grad_norm": "losses/pg_grad_norm",
             "approx_kl": "losses/approx_kl",
             "clipfrac": "losses/clipfrac", "f": "ptf/f", "beta": "ptf/beta",
             "transfer_weight": "ptf/transfer_weight", "epsilon": "ptf/epsilon",
             "action_std": "policy/action_std", "mean_saturation": "policy/mean_saturation",
             "transfer_gate_open": "ptf/transfer_gate_open", "option_value": "ptf/option_value",
             "option_value_spread": "ptf/option_value_spread", "value": "ptf/value",
             "executed_share": "ptf/executed_share"}
#: Option-learner values that are states, not rates: the row takes the last one, not the mean.
LAST_VALUE = ("queue_backlog", "buffer_size", "version")


def progress_fields(option_names: list[str]) -> tuple[str, ...]:
    """progress.csv's header: the curve, the diagnostics, one share column per option."""
    shares = tuple(f"option_share_{name}" for name in option_names)
    return CURVE_FIELDS + LOSS_FIELDS + OPTION_FIELDS + shares


class MetricsBoard:
    def __init__(self, run_dir: Path, config: Config, counters, option_names: list[str],
                 start_step: int = 0, quiet: bool = False):
        self.run_dir, self.config, self.counters = run_dir, config, counters
        self.option_names = option_names
        self.quiet = quiet
        # A full or failing disk is a warning, not the end of the run (workers/disk.py).
        self.failures = WriteFailures(quiet)
        # purge_step drops any points a crashed run wrote past its last checkpoint.
        self.writer = SafeSummaryWriter(run_dir, start_step or None, self.failures)
        path = run_dir / "progress.csv"
        # A resumed run keeps the header its file began with (runs made before the diagnostic
        # columns existed go on without them), so every row lines up with it.
        self.fields = _existing_header(path) or progress_fields(option_names)
        self._csv = CsvAppender(path, self.fields, self.failures)
        self.t0 = time.monotonic()
        self.last_log = self.t0
        self.last_steps = start_step
        every = config.log_every_steps
        self.next_log_step = (start_step // every + 1) * every if every else None
        self.recent = deque(maxlen=100)  # discounted returns of the last 100 episodes
        self.recent_success = deque(maxlen=100)
        self.recent_undiscounted = deque(maxlen=100)
        self.restarts = 0
        self.last_sps = 0.0
        self.row_marks: list[int] = []  # env steps right after a rollout crossed a multiple
        self._reset_interval()

    def _reset_interval(self) -> None:
        self.episodes: list[dict] = []
        self.losses: dict[str, list[float]] = {}
        self.option: dict[str, list[float]] = {}

    def write_config(self, source_paths) -> None:
        rows = "\n".join(f"|{k}|{v}|" for k, v in self.config.to_dict().items())
        srcs = "\n".join(f"|source {i}|{p}|" for i, p in enumerate(source_paths))
        self.writer.add_text("hyperparameters", f"|param|value|\n|-|-|\n{rows}\n{srcs}")

    def count_restart(self, name: str) -> None:
        self.restarts += 1
        self.writer.add_scalar("system/worker_restarts", self.restarts,
                               self.counters.get(Counter.ENV_STEPS))

    def drain(self, q) -> list[dict]:
        """Read every waiting message; keep metric ones, return them all for the supervisor."""
        out = []
        while True:
            try:
                msg = q.get_nowait()
            except queue.Empty:
                return out
            except (EOFError, OSError):
                return out
            out.append(msg)
            kind = msg.get("kind")
            if kind == Kind.EPISODE:
                self.episodes.append(msg)
                self.recent.append(msg["discounted_return"])
                self.recent_undiscounted.append(msg["return"])
                if "success" in msg:  # plain Gymnasium envs do not say
                    self.recent_success.append(msg["success"])
            elif kind == Kind.ROW:
                # A worker adds its steps to the counter before it sends the mark, so a row may
                # already have been written at that count: a mark at or below it is late, not due.
                if int(msg[Counter.ENV_STEPS]) > self.last_steps:
                    self.row_marks.append(int(msg[Counter.ENV_STEPS]))
            elif kind in (Kind.LOSSES, Kind.OPTION):
                target = self.losses if kind == Kind.LOSSES else self.option
                for k, v in msg.items():
                    if k not in ("kind", "who") and v is not None:
                        target.setdefault(k, []).append(v)

    def due(self) -> bool:
        """Whether the next row is due: by env steps with ``log_every_steps``, else by wall time."""
        if self.next_log_step is not None:
            return bool(self.row_marks) or \
                self.counters.get(Counter.ENV_STEPS) >= self.next_log_step
        return time.monotonic() - self.last_log >= self.config.log_every

    def poll_interval(self, longest: float = 0.05) -> float:
        """How long the supervisor may sleep before it looks again.

        Logging by steps, it wakes about when the next multiple is due (from the current step
        rate), so a row is written within about one rollout of it; by wall time, ``longest``.
        """
        if self.next_log_step is None:
            return longest
        step = self.counters.get(Counter.ENV_STEPS)
        remaining = self.next_log_step - step
        since = time.monotonic() - self.last_log  # the rate right now, also before the first row
        rate = max(self.last_sps, (step - self.last_steps) / since if since > 0 else 0.0, 1.0)
        return float(min(longest, max(5e-4, 0.5 * remaining / rate)))

    def log_if_due(self, force: bool = False) -> None:
        if not force and not self.due():
            return
        now = time.monotonic()
        snap = self.counters.snapshot()
        step = snap["env_steps"]
        if self.row_marks and not force:  # the crossing rollout's count (local backend)
            step = min(self.row_marks)
        self.row_marks = [m for m in self.row_marks if m > step]
        sps = (step - self.last_steps) / max(now - self.last_log, 1e-9)
        w = self.writer
        w.add_scalar("charts/SPS", sps, step)
        row = {"env_steps": step, "wall_s": round(now - self.t0, 2), "episodes": snap["episodes"],
               "sps": round(sps, 1)}
        eps = self.episodes
        if eps:
            for tag, key in (("discounted_return", "discounted_return"),
                             ("episodic_return", "return"), ("episodic_length", "length"),
                             ("success_rate", "success")):
                values = [e[key] for e in eps if key in e]
                if values:
                    row[tag] = float(np.mean(values))
                    w.add_scalar(f"charts/{tag}", row[tag], step)
            if "switches" in eps[0]:
                freq = float(np.mean([e["switches"] / max(e["length"], 1) for e in eps]))
                w.add_scalar("ptf/option_switch_frequency", freq, step)
                row["option_switch_frequency"] = freq
                steps = np.sum([e["option_steps"] for e in eps], axis=0)
                total = max(int(steps.sum()), 1)
                for name, s in zip(self.option_names, steps):
                    w.add_scalar(f"ptf/option_share/{name}", s / total, step)
                    row[f"option_share_{name}"] = s / total
        for k, values in self.losses.items():
            row[k] = float(np.mean(values))
            w.add_scalar(LOSS_TAGS.get(k, f"losses/{k}"), row[k], step)
        for k, values in self.option.items():
            row[k] = float(values[-1] if k in LAST_VALUE else np.mean(values))
            w.add_scalar(f"option/{k}", row[k], step)
        if self.config.uses_options:
            for k in ("batches_dropped", "transitions_received"):
                row[k] = snap[k]
                w.add_scalar(f"option/{k}", snap[k], step)
        self._csv.writerow([_cell(row.get(k)) for k in self.fields])
        if not self.quiet:
            print(self._progress_line(step, sps, snap), flush=True)
        self.last_log, self.last_steps, self.last_sps = now, step, sps
        if self.next_log_step is not None:
            every = self.config.log_every_steps
            self.next_log_step = (step // every + 1) * every
        self._reset_interval()

    def _progress_line(self, step: int, sps: float, snap: dict) -> str:
        total = self.config.total_steps
        parts = [f"[{time.monotonic() - self.t0:7.1f}s]",
                 f"steps {step:>11,}/{total:,} ({100 * step / total:5.1f}%)",
                 f"SPS {sps:>7,.0f}", f"episodes {snap['episodes']:,}"]
        if self.recent:
            parts.append(f"disc.return {np.mean(self.recent):.3f}")
            if self.recent_success:
                parts.append(f"success {np.mean(self.recent_success):.2f}")
            parts.append(f"(last {len(self.recent)})")
        if self.recent_undiscounted and not self.recent_success:
            parts.append(f"return {np.mean(self.recent_undiscounted):.1f}")
        if self.option.get("updates_per_s"):
            parts.append(f"option upd/s {np.mean(self.option['updates_per_s']):,.0f}")
        if self.restarts:
            parts.append(f"restarts {self.restarts}")
        return "  ".join(parts)

    def close(self, final: bool = False) -> None:
        if final:
            # A last row, unless the one at this count is written and nothing came since: the
            # workers' and the learner's last reports arrive after their final step.
            moved = self.counters.get(Counter.ENV_STEPS) > self.last_steps
            if moved or self.episodes or self.losses or self.option:
                self.log_if_due(force=True)
            write_hparams(self.writer, self.config, self.run_dir, self.last_steps, self.recent,
                          self.option_names)
        self.writer.flush()
        self.writer.close()
        self._csv.close()


def _existing_header(path: Path) -> tuple[str, ...] | None:
    """The header row of an existing, non-empty progress.csv, else None."""
    try:
        with open(path, newline="") as f:
            header = next(csv.reader(f), None)
    except OSError:
        return None
    return tuple(header) if header else None


def _cell(value) -> str:
    """A CSV cell: blank for nothing logged, floats to 6 significant digits (the file stays small)."""
    if value is None:
        return ""
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
