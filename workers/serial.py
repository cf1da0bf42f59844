"""``--serial``: the whole run in this one process, for debugging (docs/DESIGN.md, "Processes").

The supervisor's loop (workers/driver.py ``drive``: messages in, rows, snapshots, checkpoints)
runs as it does for processes, and each of its turns is one worker rollout and update
(``rollout_and_update``), then one option-learner step over what that rollout pushed, learning
up to ``--option-update-ratio`` per transition, then the reports. The same classes, the same
channels, no child: a breakpoint() anywhere stops the run there, and for a seed every row is
the same but for its wall-time columns, because rows come by env steps and reports per turn.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from a3c_ptf.config import Config
from workers.seams import LocalSeams
from workers.supervisor import Supervisor, worker_class


class SerialRun(Supervisor):
    """A supervisor whose one worker and option learner are objects in its own process."""

    #: The process whose lanes the in-process worker and learner write (LaneQueue's lanes are
    #: found by process name).
    LANE = "MainProcess"

    def __init__(self, config: Config, resume: str | None = None, quiet: bool = False):
        if not config.log_every_steps:  # rows by wall time would differ from run to run
            config = dataclasses.replace(config, log_every_steps=max(1, config.total_steps // 100))
        super().__init__(config, resume=resume, quiet=quiet)
        self.worker = self.learner = None

    def _start_server(self) -> None:
        """None: no children (the server's preload would take the other core for ~2 s)."""

    def worker_names(self) -> list[str]:
        return [self.LANE]

    def child_names(self) -> list[str]:
        return []

    def run(self) -> int:
        """Train; the process-wide torch settings a child would take are undone after."""
        threads, validate = torch.get_num_threads(), torch.distributions.Distribution._validate_args
        try:
            return super().run()
        finally:  # an in-process caller (a test, a notebook) gets its own settings back
            torch.set_num_threads(threads)
            torch.distributions.Distribution.set_default_validate_args(validate)

    def start_children(self) -> None:
        """The worker and the learner, built as their processes build them, but here."""
        torch.set_num_threads(1)
        torch.distributions.Distribution.set_default_validate_args(False)
        np.random.seed(self.config.seed)
        if self.ctx.option_store is not None:
            from workers.option_learner import OptionLearner

            self.learner = OptionLearner(self.ctx)
        self.worker = worker_class(self.config.algo)(0, self.config, self.ctx.source_paths,
                                                     LocalSeams(self.ctx))

    def _pause(self) -> None:
        """One turn: a rollout and its update, the learner on what it pushed, the reports."""
        worker = self.worker
        if worker.seams.should_stop():
            return
        worker.rollout_and_update()
        worker.losses.send_due(worker.seams, worker.rank, force=True)
        if self.learner is not None:
            self.learner.step(max_updates=math.inf)  # all the ratio allows: no race to lose
            self.learner.report_if_due(every=0)

    def _restart_dead(self) -> None:
        """Nothing runs apart: an exception ends the run with its traceback."""


def train_serial(config: Config, resume: str | None = None, quiet: bool = False) -> int:
    """``--serial``: build everything, train in this process, return the exit status."""
    return SerialRun(config, resume=resume, quiet=quiet).run()
