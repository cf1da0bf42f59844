"""The supervisor's board: children's messages in, TensorBoard tags, a CSV and a progress line out.

One writer for the whole run (SPEC §8 tags, CleanRL-style names). Every ``log_every`` seconds
the means of what arrived since the last point are written at the current global env step, a
row goes to ``progress.csv`` (what the experiment runner reads), and one line is printed.
"""
from __future__ import annotations

import csv
import queue
import time
from collections import deque
from pathlib import Path

import numpy as np
from torch.utils.tensorboard import SummaryWriter

from a3c_ptf.config import Config
from workers.hparams import write_hparams

CSV_FIELDS = ("env_steps", "wall_s", "episodes", "discounted_return", "episodic_return",
              "episodic_length", "success_rate", "sps", "option_switch_frequency")


class MetricsBoard:
    def __init__(self, run_dir: Path, config: Config, counters, option_names: list[str],
                 start_step: int = 0, quiet: bool = False):
        self.run_dir, self.config, self.counters = run_dir, config, counters
        self.option_names = option_names
        self.quiet = quiet
        # purge_step drops any points a crashed run wrote past its last checkpoint.
        self.writer = SummaryWriter(str(run_dir), purge_step=start_step or None)
        new_csv = not (run_dir / "progress.csv").exists()
        self._csv_file = open(run_dir / "progress.csv", "a", newline="")
        self._csv = csv.writer(self._csv_file)
        if new_csv:
            self._csv.writerow(CSV_FIELDS)
        self.t0 = time.monotonic()
        self.last_log = self.t0
        self.last_steps = start_step
        self.recent = deque(maxlen=100)  # discounted returns of the last 100 episodes
        self.recent_success = deque(maxlen=100)
        self.recent_undiscounted = deque(maxlen=100)
        self.restarts = 0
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
                               self.counters.get("env_steps"))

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
            if kind == "episode":
                self.episodes.append(msg)
                self.recent.append(msg["discounted_return"])
                self.recent_undiscounted.append(msg["return"])
                if "success" in msg:  # plain Gymnasium envs do not say
                    self.recent_success.append(msg["success"])
            elif kind in ("losses", "option"):
                target = self.losses if kind == "losses" else self.option
                for k, v in msg.items():
                    if k not in ("kind", "who") and v is not None:
                        target.setdefault(k, []).append(v)

    def log_if_due(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self.last_log < self.config.log_every:
            return
        snap = self.counters.snapshot()
        step = snap["env_steps"]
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
        names = {"policy_loss": "losses/policy_loss", "value_loss": "losses/value_loss",
                 "entropy": "losses/entropy", "transfer_loss": "losses/transfer_loss",
                 "grad_norm": "losses/grad_norm", "approx_kl": "losses/approx_kl",
                 "clipfrac": "losses/clipfrac", "f": "ptf/f", "beta": "ptf/beta",
                 "transfer_weight": "ptf/transfer_weight", "epsilon": "ptf/epsilon"}
        for k, values in self.losses.items():
            w.add_scalar(names.get(k, f"losses/{k}"), float(np.mean(values)), step)
        for k, values in self.option.items():
            agg = values[-1] if k in ("queue_backlog", "buffer_size", "version") else np.mean(values)
            w.add_scalar(f"option/{k}", float(agg), step)
        if self.config.uses_options:
            w.add_scalar("option/batches_dropped", snap["batches_dropped"], step)
            w.add_scalar("option/transitions_received", snap["transitions_received"], step)
        self._csv.writerow([row.get(k, "") for k in CSV_FIELDS])
        self._csv_file.flush()
        if not self.quiet:
            print(self._progress_line(step, sps, snap), flush=True)
        self.last_log, self.last_steps = now, step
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
            self.log_if_due(force=True)
            write_hparams(self.writer, self.config, self.run_dir, self.last_steps, self.recent,
                          self.option_names)
        self.writer.flush()
        self.writer.close()
        self._csv_file.close()

