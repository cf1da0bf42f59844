"""The supervisor (main process): starts, watches, restarts and stops every child.

It owns the one TensorBoard writer; children send it small metric dicts through a queue. It
writes checkpoints atomically, restarts a worker that died (a new seed offset, counted as
``system/worker_restarts``), restarts a dead option learner from its last published parameters
(its replay is lost, and the log says so), and on SIGINT / SIGTERM ends every child within a few
seconds, writes a final checkpoint and returns 130 / 143.
"""
from __future__ import annotations

import os
import signal
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np
import torch
import torch.multiprocessing as mp

from a3c_ptf.checkpoint import CHECKPOINT_NAME, load_checkpoint, save_atomic
from a3c_ptf.config import Config
from a3c_ptf.networks import OptionNetwork
from a3c_ptf.shared import ParameterStore, SharedAdam
from a3c_ptf.sources import default_source_paths, load_source, save_source
from workers.common import (RunContext, SharedCounters, build_models, domain_of, make_env,
                            obs_dim, resolve_task)
from workers.metrics import MetricsBoard

#: How long a child gets to finish after ``stop`` is set before it is terminated, then killed.
STOP_GRACE_S = 3.0
#: A worker that keeps dying this many times in a row stops the run instead of looping.
MAX_RAPID_RESTARTS = 5


def worker_target(algo: str):
    """The process entry point of an algorithm's workers."""
    if algo in ("a3c", "ptf-a3c"):
        from workers.actor import run_actor
        return run_actor
    if algo in ("ppo", "ptf-ppo"):
        from workers.sampler import run_sampler
        return run_sampler
    if algo == "caps":
        from workers.caps import run_caps
        return run_caps
    raise ValueError(f"unknown algorithm {algo!r}")


def n_options(config: Config, n_sources: int, action_space) -> int:
    """PTF: one option per source; Deep-CAPS: the sources plus the primitive policies."""
    if config.algo == "caps":
        from a3c_ptf.caps import primitive_actions
        return n_sources + len(primitive_actions(action_space))
    return n_sources


def run_name(config: Config) -> str:
    """CleanRL-style ``{task}__{algo}__{seed}__{time}``."""
    label, _ = resolve_task(config)
    return f"{label.replace('/', '-')}__{config.algo}__{config.seed}__{int(time.time())}"


@dataclass
class Child:
    """One supervised process and how to start it again."""

    name: str
    target: object
    args: tuple
    process: mp.Process | None = None
    restarts: int = 0
    started_at: float = 0.0
    rapid_failures: int = 0


class Supervisor:
    def __init__(self, config: Config, resume: str | None = None, quiet: bool = False):
        self.quiet = quiet
        self.mp = mp.get_context("spawn")
        checkpoint = None
        if resume is not None:
            checkpoint, path = load_checkpoint(resume)
            self.run_dir = Path(resume) if Path(resume).is_dir() else Path(resume).parent
            self.say(f"resuming {self.run_dir} from {path.name} at env step "
                     f"{checkpoint['counters']['env_steps']:,}")
        config.validate()
        self.config = config
        probe = make_env(config)
        self.observation_space, self.action_space = probe.observation_space, probe.action_space
        self.source_paths = self._source_paths(probe)
        probe.close()
        if resume is None:
            self.run_dir = Path(config.logdir) / (config.run_name or run_name(config))
        self.run_dir.mkdir(parents=True, exist_ok=True)

        actor, critic = build_models(config, self.observation_space, self.action_space)
        if checkpoint is not None:
            actor.load_state_dict(checkpoint["actor"])
            critic.load_state_dict(checkpoint["critic"])
        actor.share_memory()
        critic.share_memory()
        optimizer = SharedAdam(list(actor.parameters()) + list(critic.parameters()), lr=config.lr)
        if checkpoint is not None:
            optimizer.load_state_dict(checkpoint["optimizer"])
        counters = SharedCounters(self.mp)
        if checkpoint is not None:
            counters.load(checkpoint["counters"])
        self.ctx = RunContext(config, actor, critic, optimizer, counters,
                              metrics=self.mp.Queue(), stop=self.mp.Event(),
                              source_paths=[str(p) for p in self.source_paths])
        if config.uses_options:
            self.ctx.n_options = n_options(config, len(self.source_paths), self.action_space)
            net = OptionNetwork(obs_dim(self.observation_space), self.ctx.n_options,
                                hidden=(config.option_hidden,) * 2, activation=config.activation)
            if checkpoint is not None and checkpoint.get("option_network"):
                net.load_state_dict(checkpoint["option_network"])
            self.ctx.option_store = ParameterStore(net)
            self.ctx.option_store.publish(net)
            self.ctx.transitions = self.mp.Queue(maxsize=config.option_queue_size)
            self._option_net = net  # a scratch copy to read the store into for checkpoints
        self.board = MetricsBoard(self.run_dir, config, counters,
                                  [Path(p).stem for p in self.source_paths],
                                  start_step=counters.get("env_steps"), quiet=quiet)
        self.children: list[Child] = []
        self.signal_received: int | None = None
        self.fatal: str | None = None

    # ------------------------------------------------------------------------------------
    def say(self, line: str) -> None:
        if not self.quiet:
            print(line, flush=True)

    def _source_paths(self, env) -> list[Path]:
        if not self.config.uses_options:
            return []
        if self.config.sources:
            paths = [Path(p) for p in self.config.sources]
        else:
            domain = domain_of(self.config)
            if domain is None:
                raise ValueError(f"--algo {self.config.algo} on a plain Gymnasium env needs "
                                 f"--sources FILE [FILE ...]")
            paths = default_source_paths(domain)
        for p in paths:
            load_source(p, env)  # fails early, with one line, on a missing or unfit file
        return paths

    def _start(self, child: Child) -> None:
        child.process = self.mp.Process(target=child.target, args=child.args + (child.restarts,),
                                        name=child.name, daemon=True)
        child.process.start()
        child.started_at = time.monotonic()

    def start_children(self) -> None:
        from workers.option_learner import run_option_learner

        if self.ctx.option_store is not None:
            self.children.append(Child("option-learner", run_option_learner, (self.ctx,)))
        target = worker_target(self.config.algo)
        for rank in range(self.config.workers):
            self.children.append(Child(f"worker-{rank}", target, (rank, self.ctx)))
        for c in self.children:
            self._start(c)

    # ------------------------------------------------------------------------------------
    def _on_signal(self, signum, _frame) -> None:
        if self.signal_received is None:
            self.signal_received = signum
            self.ctx.stop.set()
        else:  # a second Ctrl-C: stop waiting
            raise KeyboardInterrupt

    def run(self) -> int:
        """Train to the step budget (or a signal); returns the process exit status."""
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.start_children()
            self.board.write_config(self.source_paths)
            self.say(f"run folder {self.run_dir}  (tensorboard --logdir {self.config.logdir})")
            last_checkpoint = time.monotonic()
            every = self.config.policy_snapshot_every
            next_snapshot = (self.ctx.counters.get("env_steps") // every + 1) * every if every else None
            while True:
                self._pump()
                if next_snapshot is not None and \
                        self.ctx.counters.get("env_steps") >= next_snapshot:
                    self.save_policy(self.run_dir / "snapshots" / f"policy_{next_snapshot}.pt")
                    next_snapshot += every
                if self.fatal or self.ctx.stop.is_set():
                    break
                if self.ctx.counters.get("env_steps") >= self.config.total_steps:
                    break
                self._watch_children()
                if time.monotonic() - last_checkpoint >= self.config.checkpoint_every:
                    self.checkpoint()
                    last_checkpoint = time.monotonic()
                time.sleep(0.05)
        finally:
            self.ctx.stop.set()
            self._stop_children()
            self._pump()
            if self.fatal is None or "non-finite" not in self.fatal:
                self.checkpoint()  # a non-finite run keeps its last good checkpoint instead
            self.board.close(final=True)
            for s, h in old.items():
                signal.signal(s, h)
        if self.fatal:
            print(f"error: {self.fatal}; the last good checkpoint is in {self.run_dir}",
                  file=sys.stderr, flush=True)
            return 1
        if self.signal_received is not None:
            self.say(f"stopped by {signal.Signals(self.signal_received).name}; "
                     f"checkpoint in {self.run_dir}")
            return 128 + self.signal_received
        return 0

    def _pump(self) -> None:
        """Drain the children's messages into the board; log and print when due."""
        for msg in self.board.drain(self.ctx.metrics):
            if msg["kind"] == "fatal":
                self.fatal = f"{msg['who']}: {msg['error']}"
            elif msg["kind"] == "error":
                self.say(f"{msg['who']} crashed: {msg['error']}")
        self.board.log_if_due()

    def _watch_children(self) -> None:
        for c in self.children:
            if c.process.is_alive():
                continue
            code = c.process.exitcode
            c.process.join(timeout=0)
            if self.ctx.stop.is_set():
                return
            if c.name.startswith("worker") and code == 0 and \
                    self.ctx.counters.get("env_steps") >= self.config.total_steps:
                continue  # finished its share
            c.rapid_failures = c.rapid_failures + 1 if time.monotonic() - c.started_at < 5 else 1
            if c.rapid_failures > MAX_RAPID_RESTARTS:
                self.fatal = f"{c.name} keeps dying (exit code {code}); see the messages above"
                return
            c.restarts += 1
            self.board.count_restart(c.name)
            if c.name == "option-learner":
                self.say(f"option learner died (exit code {code}); restarting it from its last "
                         f"published parameters — its replay buffer is lost")
            else:
                self.say(f"{c.name} died (exit code {code}); restarting it "
                         f"(restart {c.restarts})")
            self._start(c)

    def _stop_children(self) -> None:
        deadline = time.monotonic() + STOP_GRACE_S
        for c in self.children:
            while c.process is not None and c.process.is_alive() and time.monotonic() < deadline:
                self.board.drain(self.ctx.metrics)  # a child cannot exit with unflushed puts
                c.process.join(timeout=0.05)
        for c in self.children:
            if c.process is not None and c.process.is_alive():
                c.process.terminate()
        for c in self.children:
            if c.process is not None:
                c.process.join(timeout=1.0)
                if c.process.is_alive():
                    c.process.kill()
                    c.process.join(timeout=1.0)
        self.board.drain(self.ctx.metrics)

    # ------------------------------------------------------------------------------------
    def checkpoint(self) -> Path:
        """Model, optimizer, counters, option network and config, written atomically."""
        ctx = self.ctx
        state = {
            "format": "a3c_ptf.checkpoint/1",
            "config": self.config.to_dict(),
            "actor": {k: v.detach().clone() for k, v in ctx.actor.state_dict().items()},
            "critic": {k: v.detach().clone() for k, v in ctx.critic.state_dict().items()},
            "optimizer": ctx.optimizer.state_dict(),
            "counters": ctx.counters.snapshot(),
            "source_paths": [str(p) for p in self.source_paths],
            "saved_at": datetime.now().isoformat(timespec="seconds"),
        }
        if ctx.option_store is not None:
            ctx.option_store.pull_into(self._option_net)
            state["option_network"] = {k: v.clone() for k, v in
                                       self._option_net.state_dict().items()}
        path = save_atomic(state, self.run_dir / CHECKPOINT_NAME, keep_previous=True)
        self.save_policy(self.run_dir / "policy.pt")
        return path

    def save_policy(self, path: Path) -> Path:
        """The current global actor as a source-policy file (SPEC §7)."""
        label, task = resolve_task(self.config)
        return save_source(path, self.ctx.actor, self.observation_space, self.action_space,
                           task=task or label, hidden=self.config.hidden,
                           activation=self.config.activation,
                           env_steps=int(self.ctx.counters.get("env_steps")))


def train(config: Config, resume: str | None = None, quiet: bool = False) -> int:
    """Build everything, train, and return the exit status (0, 1, 130 or 143)."""
    return Supervisor(config, resume=resume, quiet=quiet).run()
