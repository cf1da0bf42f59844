"""What every worker kind (A3C, PPO, Deep-CAPS) shares: its process body, its seeded env, a
rollout's columns, the episode statistics and the loss summaries it sends (docs/DESIGN.md,
"Processes")."""
from __future__ import annotations

import signal
import time
import traceback

import numpy as np
import torch

from a3c_ptf.contract import Kind, Seams
from workers.common import RunContext, make_env, worker_seed
from workers.seams import LocalSeams

#: Seconds between the loss summaries a worker sends to the supervisor.
REPORT_EVERY = 1.0


class EpisodeTracker:
    """Per-episode statistics: discounted (the paper's y-axis) and plain return, length, success."""

    def __init__(self, gamma: float):
        self.gamma = gamma
        self.reset()

    def reset(self) -> None:
        self.discounted = 0.0
        self.undiscounted = 0.0
        self.length = 0
        self._discount = 1.0

    def step(self, reward: float) -> None:
        self.discounted += self._discount * reward
        self.undiscounted += reward
        self._discount *= self.gamma
        self.length += 1


class LossAverager:
    """Sums the scalars of several updates so a worker reports their means once a second."""

    def __init__(self):
        self.sums: dict[str, float] = {}
        self.count = 0
        self.last = time.monotonic()

    def add(self, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count += 1

    def send_due(self, seams, who, force: bool = False) -> None:
        """The means to the supervisor, once a second (``force``: now — the last ones of a run)."""
        if self.count == 0 or (not force and time.monotonic() - self.last < REPORT_EVERY):
            return
        out = {k: v / self.count for k, v in self.sums.items()}
        self.sums, self.count, self.last = {}, 0, time.monotonic()
        seams.send({"kind": Kind.LOSSES, "who": who, **out})


def episode_message(who, episode: EpisodeTracker, success: bool | None, options=None) -> dict:
    """A finished episode's statistics for the supervisor; ``success`` None = unknown."""
    msg = {"kind": Kind.EPISODE, "who": who, "discounted_return": episode.discounted,
           "return": episode.undiscounted, "length": episode.length}
    if success is not None:
        msg["success"] = float(success)
    if options is not None:
        msg["switches"] = options.episode_switches
        msg["option_steps"] = options.episode_option_steps.tolist()
    return msg


def run_worker(worker_class, rank: int, ctx: RunContext, restart: int = 0) -> None:
    """Every worker kind's process body: run until the step budget is spent or ``stop`` is set."""
    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the supervisor's to handle
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        worker_class(rank, ctx.config, ctx.source_paths, LocalSeams(ctx), restart).run()
    except KeyboardInterrupt:
        pass
    except Exception as e:  # a child's crash must reach the supervisor as one clear message
        ctx.metrics.put({"kind": Kind.ERROR, "who": f"worker {rank}",
                         "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()})
        raise


class Rollout(dict):
    """A rollout's steps as columns (``obs``, ``actions``, ``rewards``, ``next_obs``, …), one
    list each, in step order (Alg. 1 l. 8–11)."""

    def add(self, **step) -> None:
        for column, value in step.items():
            self.setdefault(column, []).append(value)


class Worker:
    """A worker's start, whatever its algorithm: one seed (per rank and restart) for torch, numpy
    and the env, the env at its first observation, and the episode and loss bookkeeping."""

    def __init__(self, rank: int, config, seams: Seams, restart: int = 0):
        self.rank, self.cfg, self.seams = rank, config, seams
        seed = worker_seed(config, rank, restart)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.env = make_env(config)
        self.env.action_space.seed(seed)
        self.obs, _ = self.env.reset(seed=seed)
        self.episode = EpisodeTracker(config.gamma)
        self.losses = LossAverager()

    def run(self) -> None:
        while not self.seams.should_stop():
            self.rollout_and_update()
        self.losses.send_due(self.seams, self.rank, force=True)  # a short run's too

    def rollout_and_update(self) -> None:
        raise NotImplementedError
