"""The supervisor (main process): starts, watches, restarts and stops every child.

It owns the one TensorBoard writer; children send it small metric dicts through a queue. It
writes checkpoints atomically, restarts a worker that died (a new seed offset, counted as
``system/worker_restarts``), restarts a dead option learner from its last published parameters
(its replay is lost, and the log says so), and on SIGINT / SIGTERM ends every child within a few
seconds, writes a final checkpoint and returns 130 / 143. The children's channels (metrics,
transitions, the stop flag) are lock-free shared memory (``workers/channels.py``), so a child
killed at any instant cannot wedge the others; ``children.json`` in the run folder names every
child's pid. docs/RELIABILITY.md has the table of failure cases.
"""
from __future__ import annotations

import importlib
import json
import math
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.multiprocessing as mp

from a3c_ptf.checkpoint import load_checkpoint
from a3c_ptf.config import Config
from a3c_ptf.contract import Counter, Kind
from a3c_ptf.networks import build_option_network
from a3c_ptf.shared import ParameterStore, SharedAdam, flatten_parameters_
from workers.channels import LaneQueue, StopFlag, release_orphaned_lock, transition_lane_bytes
from workers.common import RunContext, SharedCounters, build_models, obs_dim, space_shapes
from workers.driver import RunBase, failures_in_a_row, n_options, option_names
from workers.metrics import MetricsBoard
from workers.process_start import WORKERS, start_context, start_server
from workers.resources import check_memory, check_processes, memory_needed_bytes

#: How long a child gets to finish after ``stop`` is set before it is terminated (SIGTERM), and
#: then before it is killed (SIGKILL): together well inside the 5 s a stop may take.
STOP_GRACE_S = 2.5
TERMINATE_GRACE_S = 1.0
#: A worker that keeps dying this many times in a row stops the run instead of looping.
MAX_RAPID_RESTARTS = 5
#: A child that dies within this many seconds of its start died "right away" (a spawned child
#: needs a few seconds just to import torch on a busy machine).
RAPID_S = 20.0
#: Upper bound on the shared memory of the transitions queue, all lanes together.
TRANSITIONS_MAX_BYTES = 64 << 20
#: The file, in the run folder, naming the pid of the supervisor and of every child (kept current
#: across restarts; removed when the run ends).
CHILDREN_FILE = "children.json"


def _worker_part(algo: str, part: int):
    if algo not in WORKERS:
        raise ValueError(f"unknown algorithm {algo!r}")
    module = WORKERS[algo][0]
    return getattr(importlib.import_module(module), WORKERS[algo][part])


def worker_target(algo: str):
    """The process entry point of an algorithm's workers."""
    return _worker_part(algo, 2)


def worker_class(algo: str):
    """The class of an algorithm's workers (what ``worker_target`` runs; ``--serial`` too)."""
    return _worker_part(algo, 1)


def child_main(target, args: tuple) -> None:
    """Every child's entry point: run ``target(*args)``, then leave at once.

    ``os._exit`` skips the interpreter's teardown (a second or two with torch loaded, on a busy
    machine), which would otherwise eat most of the time a stop may take. Nothing is lost by it:
    the channels are shared memory written synchronously, with no feeder thread to flush.
    """
    code = 0
    try:
        target(*args)
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException:  # the child's own handler already told the supervisor; keep the trace
        traceback.print_exc()
        code = 1
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
    os._exit(code)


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
    last_error: str | None = None  # the last "error" message it sent


class Supervisor(RunBase):
    def __init__(self, config: Config, resume: str | None = None, quiet: bool = False):
        self.quiet = quiet
        self.mp = start_context(compiles=config.uses_options)
        checkpoint = None
        if resume is not None:
            checkpoint, path = load_checkpoint(
                resume, on_skip=lambda why: self.say(f"skipping a checkpoint: {why}"))
            self.run_dir = Path(resume) if Path(resume).is_dir() else Path(resume).parent
        # Everything below that can fail on bad input does so before any child process exists.
        config.validate()
        self.config = config
        self._prepare_run(checkpoint, path if checkpoint is not None else None, resume)
        self._start_server()  # (launch.py's already runs) its imports overlap the set-up below

        torch.manual_seed(config.seed)  # the initial weights are the seed's too
        actor, critic = build_models(config, self.observation_space, self.action_space)
        # θ, θ_v and then Adam's moments laid out flat: the Hogwild step is one op each
        flatten_parameters_(list(actor.parameters()) + list(critic.parameters()), shared=True)
        actor.share_memory()
        critic.share_memory()
        optimizer = SharedAdam(list(actor.parameters()) + list(critic.parameters()), lr=config.lr)
        counters = SharedCounters(self.mp)
        net = None
        if config.uses_options:
            n_opt = n_options(config, len(self.source_paths), self.action_space)
            net = build_option_network(config, obs_dim(self.observation_space), n_opt)
        if checkpoint is not None:
            self.load_state(checkpoint, path, actor, critic, optimizer, counters.load, net)
            self.say(f"resuming {self.run_dir} from {path.name} at env step "
                     f"{checkpoint['counters']['env_steps']:,}")
        self.ctx = RunContext(config, actor, critic, optimizer, counters,
                              metrics=LaneQueue(self.child_names() + ["MainProcess"]),
                              stop=StopFlag(), source_paths=[str(p) for p in self.source_paths],
                              supervisor_pid=os.getpid(),
                              **space_shapes(self.observation_space, self.action_space))
        if net is not None:
            self.ctx.n_options = n_opt
            self.ctx.option_store = ParameterStore(net)
            self.ctx.option_store.publish(net)
            workers = self.worker_names()
            per_lane = math.ceil(config.option_queue_size / len(workers))
            rows = max(config.t_max, config.rollout_steps if "ppo" in config.algo else 0)
            act_dim = int(np.prod(self.action_space.shape)) if self.action_space.shape else 1
            lane_bytes = transition_lane_bytes(rows, obs_dim(self.observation_space), act_dim,
                                               n_opt, per_lane, TRANSITIONS_MAX_BYTES,
                                               len(workers))
            self.ctx.transitions = LaneQueue(workers, lane_bytes, max_messages=per_lane)
            self._option_net = net  # a scratch copy to read the store into for checkpoints
        self.board = MetricsBoard(self.run_dir, config, counters,
                                  option_names(config, self.source_paths),
                                  start_step=counters.get(Counter.ENV_STEPS), quiet=quiet)
        self.children: list[Child] = []
        self.signal_received: int | None = None
        self.fatal: str | None = None
        self.nonfinite = False  # a NaN / inf was seen: the checkpoint on disk is kept as it is
        self._failed_writes: dict[str, str] = {}  # a periodic write that failed -> its file
        self._hurry = False  # a second signal: do not wait for the children

    def _check_machine(self) -> None:
        """Too many processes for the cores, or a replay buffer too big for the memory: refused
        with one line, where a thousand processes would hang the machine and an allocation
        that cannot succeed would crash the learner over and over."""
        config = self.config
        check_processes(config)
        n_opt = (n_options(config, len(self.source_paths), self.action_space)
                 if config.uses_options else 0)
        check_memory(memory_needed_bytes(config, self.observation_space, self.action_space,
                                         n_opt, self._shared_bytes(n_opt)), config)

    def _shared_bytes(self, n_opt: int) -> int:
        """The shared models (with Adam's two moments) and the children's queues."""
        config = self.config
        models = list(build_models(config, self.observation_space, self.action_space))
        size = 3 * sum(p.numel() * p.element_size() for m in models for p in m.parameters())
        lanes = config.workers + 2  # every child and the supervisor write metrics
        size += lanes * (1 << 20)  # LaneQueue's default lane
        if n_opt:
            net = build_option_network(config, obs_dim(self.observation_space), n_opt)
            size += 2 * sum(p.numel() * p.element_size() for p in net.parameters())
            size += TRANSITIONS_MAX_BYTES
        return size

    def _start_server(self) -> None:
        """The children's forkserver, started now (workers/process_start.py)."""
        start_server(self.mp)

    # ------------------------------------------------------------------------------------
    def worker_names(self) -> list[str]:
        return [f"worker-{rank}" for rank in range(self.config.workers)]

    def child_names(self) -> list[str]:
        """Every child process's name; each one is a lane of the metrics queue."""
        return (["option-learner"] if self.config.uses_options else []) + self.worker_names()

    def _start(self, child: Child) -> None:
        child.process = self.mp.Process(target=child_main, name=child.name, daemon=True,
                                        args=(child.target, child.args + (child.restarts,)))
        # A terminal's Ctrl-C goes to the whole process group; the children must leave it to the
        # supervisor (which stops them in order), also while they are still importing, before
        # their own signal(SIGINT, SIG_IGN). A blocked signal stays blocked across fork + exec:
        # in a spawned child, and in the forkserver (started by start_server, or by the first
        # child's start, here) and so in every child forked from it.
        old_mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            child.process.start()
        except BaseException:
            child.process = None  # never started: nothing to watch, stop or reap
            raise
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old_mask)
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
        self._write_children()

    def _write_children(self) -> None:
        """``children.json``: who is running under which pid (for people and for tests)."""
        info = {"supervisor": os.getpid(),
                "children": {c.name: c.process.pid for c in self.children if c.process},
                "restarts": {c.name: c.restarts for c in self.children}}
        tmp = self.run_dir / (CHILDREN_FILE + ".tmp")
        try:
            tmp.write_text(json.dumps(info, indent=1))
            os.replace(tmp, self.run_dir / CHILDREN_FILE)
        except OSError as e:  # a full disk must not stop a restart; the old file stays
            tmp.unlink(missing_ok=True)
            self.board.failures.failed(CHILDREN_FILE, e, "the children's pids there may be "
                                       "out of date")
        else:
            self.board.failures.worked(CHILDREN_FILE)

    # ------------------------------------------------------------------------------------
    @property
    def counters(self):
        return self.ctx.counters

    def _ask_to_stop(self) -> None:
        self.ctx.stop.set()

    def run(self) -> int:
        """Train to the step budget (or a signal); returns the process exit status."""
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            self.start_children()
            self.board.write_config(self.source_paths)
            self.say(f"run folder {self.run_dir}  (tensorboard --logdir {self.run_dir.parent})")
            self.drive()
        finally:
            try:
                self._shut_down()
            finally:
                for s, h in old.items():
                    signal.signal(s, h)
        return self.exit_status()

    def _snapshot_is_finite(self) -> bool:
        return self.all_finite({f"actor.{k}": v for k, v in self.ctx.actor.state_dict().items()},
                               self.ctx.counters.get(Counter.ENV_STEPS), "actor")

    def _stopped(self) -> bool:
        return self.ctx.stop.is_set()

    def _restart_dead(self) -> None:
        self._watch_children()

    def _pause(self) -> None:
        time.sleep(self.board.poll_interval())

    def _periodic(self, write, *args) -> None:
        """A periodic write that the disk refuses (ENOSPC, EIO, ...) is a warning and is tried
        again at its next turn; the files already on disk stay as they were (docs/RELIABILITY.md,
        "Failing disks")."""
        failed = self._failed_writes
        try:
            write(*args)
        except OSError as e:
            what = Path(e.filename).name if e.filename else write.__name__
            self.board.failures.failed(what, e, "training goes on and the write is tried again "
                                       "at its next turn; the files on disk are kept as they "
                                       "were")
            failed[write.__name__] = what
        else:
            if write.__name__ in failed:
                self.board.failures.worked(failed.pop(write.__name__))

    def _shut_down(self) -> None:
        """Stop every child, then the final checkpoint (unless non-finite) and TensorBoard."""
        try:
            self.ctx.stop.set()
            self._stop_children()
            if self.ctx.option_store is not None:
                self.ctx.option_store.recover()  # a learner killed in the middle of a publish
            self._drain()
            self._final_checkpoint()
        finally:
            self.board.close(final=True)
            (self.run_dir / CHILDREN_FILE).unlink(missing_ok=True)

    def _drain(self) -> None:
        """Read the children's messages into the board; act on crashes and fatal errors."""
        for msg in self.board.drain(self.ctx.metrics):
            kind = msg.get("kind")
            if kind == Kind.FATAL:
                self._on_fatal(msg)
            elif kind == Kind.ERROR:
                self.say(f"{msg['who']} crashed: {msg['error']}")
                name = str(msg.get("who", "")).replace(" ", "-")
                for c in self.children:
                    if c.name == name:
                        c.last_error = msg["error"]

    def _take_in(self) -> None:
        """Drain the children's messages into the board; log and print when due."""
        self._drain()
        self.board.log_if_due()

    def _watch_children(self) -> None:
        """Restart every child that died (or stop the run if one keeps dying right away)."""
        dead = [c for c in self.children if c.process is None or not c.process.is_alive()]
        if dead:
            self._drain()  # its last "error" message, for the log and a fatal message
        for c in dead:
            code = c.process.exitcode if c.process is not None else None
            if c.process is not None:
                c.process.join(timeout=0)  # reap it: no zombie
            if self.ctx.stop.is_set():
                return
            if c.name.startswith("worker") and code == 0 and \
                    self.config.budget_spent(self.ctx.counters.get):
                continue  # finished its share
            self._release_orphaned_locks(c)
            c.rapid_failures = failures_in_a_row(c.rapid_failures, c.started_at, RAPID_S)
            why = f"exit code {code}" + (f"; last error: {c.last_error}" if c.last_error else "")
            if not self._restart_allowed(c.name, c.rapid_failures, why, MAX_RAPID_RESTARTS,
                                         RAPID_S):
                return
            c.restarts += 1
            if c.name == "option-learner":
                torn = self.ctx.option_store.recover()
                self.say(f"option learner died ({why}); restarting it from its last published "
                         f"parameters — its replay buffer is lost"
                         + (" (it died while publishing: the restarted learner's first "
                            "publication replaces the torn values)" if torn else ""))
            else:
                self.say(f"{c.name} died ({why}); restarting it (restart {c.restarts})")
            try:
                self._start(c)
            except Exception as e:  # e.g. out of memory or pids: no way to go on
                self.fatal = f"could not restart {c.name} ({type(e).__name__}: {e})"
                return
            self._write_children()

    def _release_orphaned_locks(self, child: Child) -> None:
        """The global counters' lock, if the dead child held it (else every process would hang)."""
        if release_orphaned_lock(self.ctx.counters._array.get_lock()):
            self.say(f"{child.name} died holding the counters' lock; released it")

    def _stop_children(self) -> None:
        """``stop`` is set: wait a little, then SIGTERM, then SIGKILL; reap every child."""
        procs = [c.process for c in self.children if c.process is not None]

        def wait(seconds: float) -> None:
            deadline = time.monotonic() + seconds
            while any(p.is_alive() for p in procs) and time.monotonic() < deadline and \
                    not self._hurry:
                self._drain()
                time.sleep(0.02)

        wait(STOP_GRACE_S)
        for p in procs:
            if p.is_alive():
                p.terminate()
        wait(TERMINATE_GRACE_S)
        for p in procs:
            if p.is_alive():
                p.kill()
        for p in procs:
            p.join(timeout=1.0)

    # ------------------------------------------------------------------------------------
    def checkpoint(self, final: bool = False) -> Path | None:
        """Model, optimizer, counters, option network and config, written atomically.

        Not written (and the run is stopped) if any shared value is NaN or inf: the file on disk
        stays the last good one. Returns its path, or None if nothing was written.
        """
        ctx = self.ctx
        option_network = None
        if ctx.option_store is not None:
            try:
                ctx.option_store.pull_into(self._option_net, timeout_s=2.0)
            except TimeoutError:  # the learner is stuck mid-publication; the next try may work
                self.say("checkpoint postponed: the option network is being written")
                return None
            option_network = {k: v.clone() for k, v in self._option_net.state_dict().items()}
        return self.write_checkpoint(
            {k: v.detach().clone() for k, v in ctx.actor.state_dict().items()},
            {k: v.detach().clone() for k, v in ctx.critic.state_dict().items()},
            _cloned_optimizer_state(ctx.optimizer), ctx.counters.snapshot(), option_network,
            "shared parameters")

    def save_policy(self, path: Path) -> Path:
        """The current global actor as a source-policy file (docs/SOURCES.md)."""
        return self.save_actor(path, self.ctx.actor, self.ctx.counters.get(Counter.ENV_STEPS))

def _cloned_optimizer_state(optimizer: torch.optim.Optimizer) -> dict:
    """The shared Adam's state_dict with its moments copied: workers step it while the file is
    written, and torch.save's checksum of a tensor that changes under it fails on load."""
    state = optimizer.state_dict()
    state["state"] = {i: {k: v.clone() if torch.is_tensor(v) else v for k, v in s.items()}
                      for i, s in state["state"].items()}
    return state


def train(config: Config, resume: str | None = None, quiet: bool = False) -> int:
    """Build everything, train, and return the exit status (0, 1, 130 or 143)."""
    if config.serial:
        from workers.serial import train_serial

        return train_serial(config, resume=resume, quiet=quiet)
    return Supervisor(config, resume=resume, quiet=quiet).run()
