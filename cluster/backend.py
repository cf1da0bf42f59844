"""The Ray backend: the same A3C / PTF-A3C workers on a Ray cluster, through the seams.

``train_ray(config)`` is the Ray twin of ``workers.supervisor.train``. The driver (this process)
owns the one TensorBoard writer (:class:`workers.metrics.MetricsBoard`, the same tags) and the
checkpoints (the same file format, so ``--resume`` works across backends); the rest are Ray
actors that may sit on any node:

- ``ParameterServer`` (one): the global actor, critic and Adam, the exact global counters and
  the stop flag; applies each worker's gradient the moment it arrives (A3C, no barrier);
- ``OptionLearnerActor`` (PTF, one): the unchanged option learner, fed by fire-and-forget pushes;
- ``MetricsSink`` (one): metric messages until the driver collects them;
- ``RayWorker`` (one per worker, spread over the nodes): the unchanged ``A3CWorker`` on
  :class:`cluster.seams.RaySeams`.

The driver waits on whichever worker returns first; a worker that died is replaced (a new
restart count and seed, ``system/worker_restarts``); a lost parameter server or option learner
ends the run with a final checkpoint from the driver's last copy of the parameters.
"""
from __future__ import annotations

import json
import math
import os
import queue
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch

from a3c_ptf.checkpoint import LoadError, load_checkpoint
from a3c_ptf.config import Config
from a3c_ptf.contract import Counter, Kind
from a3c_ptf.networks import build_option_network
from a3c_ptf.shared import SharedAdam
from workers.common import build_models, obs_dim
from workers.driver import RunBase, failures_in_a_row, n_options, option_names
from workers.metrics import MetricsBoard

INSTALL_HINT = "pip install -r requirements-ray.txt"
#: The algorithms whose workers run over these seams.
RAY_ALGOS = ("a3c", "ptf-a3c")
#: Seconds the driver waits for a worker to return before it looks at counters and metrics.
POLL_S = 0.1
#: How long the workers get to finish their rollout after ``stop`` before they are killed.
STOP_GRACE_S = 10.0
#: A worker replaced this many times in a row within RAPID_S of its start stops the run.
MAX_RAPID_RESTARTS = 5
RAPID_S = 30.0
#: A remote call to the server, learner or sink that takes longer than this means it is lost.
CALL_TIMEOUT_S = 30.0
#: How long the server, learner and sink may take to start (a busy node imports torch slowly;
#: a cluster without a free CPU for them never starts them).
START_TIMEOUT_S = 300.0
#: The run folder's record of every actor and the node it ran on.
ACTORS_FILE = "ray_actors.json"
ROOT = Path(__file__).resolve().parent.parent
#: What a working_dir upload to a remote cluster leaves out (besides .gitignore's entries).
UPLOAD_EXCLUDES = [".git", ".venv", ".ci-venv", "runs", "**/__pycache__"]
LOOPBACK = ("127.0.0.1", "localhost")


def import_ray(address: str | None):
    """Ray, with this project's defaults set before its first import.

    Ray never reports usage; a local instance (or one at a loopback address) binds and advertises
    127.0.0.1 only, instead of the machine's outward-facing address.
    """
    if "ray" not in sys.modules:
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if address is None or address.rsplit(":", 1)[0] in LOOPBACK:
            # Ray 2.60 reads this once, at import: off, it takes 127.0.0.1 as the node address.
            os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    try:
        import ray
    except ImportError:
        raise ValueError(f"--backend ray needs Ray, which is not installed: {INSTALL_HINT}") \
            from None
    return ray


def train_ray(config: Config, resume: str | None = None, quiet: bool = False) -> int:
    """Train on Ray and return the exit status (0, 1, 130 or 143), as ``supervisor.train``."""
    return RayRun(config, resume=resume, quiet=quiet).run()


@dataclass
class Incarnation:
    """One worker actor: which rank, which restart, and how it ended."""

    rank: int
    restart: int
    handle: object
    run_ref: object
    node_ref: object
    started_at: float
    status: str = "running"
    report: dict = field(default_factory=dict)
    node_id: str | None = None


class _CounterView:
    """The driver's latest copy of the server's counters, in the shape MetricsBoard reads."""

    def __init__(self, values: dict):
        self.values = dict(values)

    def snapshot(self) -> dict:
        return dict(self.values)

    def get(self, name: str) -> int:
        return int(self.values[name])


class RayRun(RunBase):
    def __init__(self, config: Config, resume: str | None = None, quiet: bool = False):
        self.quiet = quiet
        checkpoint = None
        if resume is not None:
            checkpoint, path = load_checkpoint(resume)
            self.run_dir = Path(resume) if Path(resume).is_dir() else Path(resume).parent
        # Everything that can fail on bad input does so before Ray starts.
        config.validate()
        if config.algo not in RAY_ALGOS:
            raise ValueError(f"--backend ray runs {' and '.join(RAY_ALGOS)} (got --algo "
                             f"{config.algo}); use --backend local for it")
        self.config = config
        self.ptf = config.algo == "ptf-a3c"
        # Ray (and every module that imports it) only now: import_ray sets its environment first.
        self.ray = import_ray(config.ray_address)
        from cluster.actors import initial_counters

        self._prepare_run(checkpoint, path if checkpoint is not None else None, resume)

        torch.manual_seed(config.seed)
        self.actor, self.critic = build_models(config, self.observation_space, self.action_space)
        optimizer = SharedAdam(list(self.actor.parameters()) + list(self.critic.parameters()),
                               lr=config.lr)
        counters = initial_counters()
        net = None
        if self.ptf:
            net = build_option_network(config, obs_dim(self.observation_space),
                                       n_options(config, len(self.source_paths), self.action_space))
        if checkpoint is not None:
            self.load_state(checkpoint, path, self.actor, self.critic, optimizer,
                            lambda saved: counters.update({k: int(v) for k, v in saved.items()
                                                           if k in counters}), net)
            self.say(f"resuming {self.run_dir} from {path.name} at env step "
                     f"{counters['env_steps']:,}")
        # The starting state, and the driver's copy of the latest one (what a final checkpoint
        # holds if the parameter server is lost).
        self.last_state = {"actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
                           "optimizer": optimizer.state_dict(), "counters": counters}
        self.last_state_at = time.monotonic()
        self.last_option = net.state_dict() if net is not None else None
        self.counters = _CounterView(counters)

        self.board: MetricsBoard | None = None
        self.ps = self.learner = self.sink = None
        self.learner_ref = None
        self.running: dict = {}  # run ObjectRef → Incarnation
        self.incarnations: list[Incarnation] = []
        self.rapid: dict[int, int] = {}
        self.placement: dict[str, str | None] = {}
        self.ps_lost = self.learner_lost = False
        self.stopping = False
        self.stop_seen = False
        self.signal_received: int | None = None
        self.fatal: str | None = None
        self.nonfinite = False
        self._hurry = False

    # ------------------------------------------------------------------------------------
    @property
    def cpus_needed(self) -> int:
        """One CPU per worker, one for the parameter server, one for the option learner."""
        return self.config.workers + 1 + int(self.ptf)

    # --- Ray ------------------------------------------------------------------------------
    def _init_ray(self) -> bool:
        """Connect (or start a local instance); True if this run started Ray and must stop it."""
        ray = self.ray
        if ray.is_initialized():  # the caller's Ray (a test, a notebook): use it as it is
            return False
        kw = dict(include_dashboard=False, namespace="a3c_ptf", log_to_driver=not self.quiet,
                  logging_level="WARNING" if self.quiet else "INFO")
        if self.config.ray_address is None:
            # A new local instance ("local": never an already running cluster), sized to the run
            # (like the local backend, it may oversubscribe the cores).
            kw.update(address="local", num_cpus=self.cpus_needed, object_store_memory=256 << 20)
        else:
            kw["address"] = self.config.ray_address
            _check_reachable(self.config.ray_address)
        try:
            ray.init(**kw)
        except ConnectionError as e:
            raise ValueError(f"--ray-address {self.config.ray_address}: {_first_line(e)}") \
                from None
        return True

    def _runtime_env(self) -> dict:
        """How the actors find this project: its folder on this machine, else an upload of it."""
        address = self.config.ray_address
        if address is None or address.rsplit(":", 1)[0] in LOOPBACK:
            path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)
            return {"env_vars": {"PYTHONPATH": path}}
        return {"working_dir": str(ROOT), "excludes": UPLOAD_EXCLUDES}

    def _check_resources(self) -> None:
        have = self.ray.cluster_resources().get("CPU", 0)
        if have < self.cpus_needed:
            learner = ", one for the option learner" if self.ptf else ""
            raise ValueError(f"the Ray cluster has {have:g} CPUs; this run needs "
                             f"{self.cpus_needed} (one per worker, one for the parameter "
                             f"server{learner}): use fewer --workers or add nodes")

    def _name(self, what: str) -> str:
        return f"{self.run_dir.name}/{what}"

    def _start_actors(self) -> None:
        from cluster.actors import MetricsSink, OptionLearnerActor, ParameterServer, RayWorker

        ray, cfg, env = self.ray, self.config.to_dict(), self._runtime_env()
        self.sink = ray.remote(num_cpus=0)(MetricsSink).options(
            name=self._name("metrics"), runtime_env=env).remote()
        state = {k: v for k, v in self.last_state.items()}
        self.ps = ray.remote(num_cpus=1)(ParameterServer).options(
            name=self._name("parameter-server"), runtime_env=env).remote(
            cfg, self.observation_space, self.action_space, state)
        self.placement["parameter-server"] = self.ps.node_id.remote()
        if self.ptf:
            shape = tuple(self.action_space.shape)
            self.learner = ray.remote(num_cpus=1, max_concurrency=4)(OptionLearnerActor).options(
                name=self._name("option-learner"), runtime_env=env).remote(
                cfg, n_options(self.config, len(self.source_paths), self.action_space),
                obs_dim(self.observation_space), shape,
                not shape, self.last_option, self.ps, self.sink)
            self.placement["option-learner"] = self.learner.node_id.remote()
            self.learner_ref = self.learner.run.remote()
        self._sources = [(p.name, p.read_bytes()) for p in self.source_paths]
        self.placement["metrics"] = self.sink.node_id.remote()
        self._worker_cls = ray.remote(num_cpus=1, scheduling_strategy="SPREAD",
                                      runtime_env=env)(RayWorker)
        for rank in range(self.config.workers):
            self._start_worker(rank, 0)
        self._await_started()

    def _await_started(self) -> None:
        """Wait until the server, learner and sink run; a failure to start is a clear error."""
        for name, ref in self.placement.items():
            try:
                self.ray.get(ref, timeout=START_TIMEOUT_S)
                continue
            except self.ray.exceptions.GetTimeoutError:
                why = (f"did not start within {START_TIMEOUT_S:.0f} s (does the cluster have a "
                       f"CPU free for it? see `ray status`)")
            except self.ray.exceptions.RayError as e:
                why = f"could not start ({_first_line(e)})"
            self.fatal = self.fatal or f"the {name} {why}"
            self.ps_lost = self.ps_lost or name == "parameter-server"
            self.learner_lost = self.learner_lost or name == "option-learner"

    def _start_worker(self, rank: int, restart: int) -> None:
        inflight = max(1, math.ceil(self.config.option_queue_size / self.config.workers))
        handle = self._worker_cls.options(name=self._name(f"worker-{rank}.{restart}")).remote(
            rank, self.config.to_dict(), self._sources, self.ps, self.learner, self.sink,
            restart, inflight)
        node_ref = handle.node_id.remote()  # before run: an actor takes its calls in order
        w = Incarnation(rank, restart, handle, handle.run.remote(), node_ref, time.monotonic())
        self.running[w.run_ref] = w
        self.incarnations.append(w)

    # --- the driver loop --------------------------------------------------------------------
    def run(self) -> int:
        """Train to the step budget (or a signal); returns the process exit status."""
        main = threading.current_thread() is threading.main_thread()
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)} \
            if main else {}
        started = False
        try:
            started = self._init_ray()
            self._check_resources()
            self.board = MetricsBoard(self.run_dir, self.config, self.counters,
                                      option_names(self.config, self.source_paths),
                                      start_step=self.counters.get(Counter.ENV_STEPS),
                                      quiet=self.quiet)
            self._start_actors()
            self.board.write_config(self.source_paths)
            self.say(f"run folder {self.run_dir}  (tensorboard --logdir {self.run_dir.parent}); "
                     f"Ray: {len(self.ray.nodes())} node(s), "
                     f"{self.ray.cluster_resources().get('CPU', 0):g} CPUs")
            if not self.fatal:
                self.drive()
        finally:
            try:
                if self.board is not None:
                    self._shut_down()
            finally:
                for s, h in old.items():
                    signal.signal(s, h)
                if started:
                    self.ray.shutdown()
        return self.exit_status()

    def _take_in(self) -> None:
        """Wait for a worker to return (replacing it if it died), then counters and metrics."""
        self._wait_and_handle(POLL_S)
        self._poll()
        self._pump()

    def _can_snapshot(self) -> bool:
        return not self.ps_lost

    def _snapshot_is_finite(self) -> bool:
        self._copy_state()
        s = self.last_state
        return self.finite_state(s["actor"], s["critic"], s["optimizer"],
                                 s["counters"][Counter.ENV_STEPS])

    def _stopped(self) -> bool:
        return self.stop_seen or self.signal_received is not None or not self.running

    def _wait_and_handle(self, timeout: float) -> None:
        """Wait for the first worker (or the learner) to return, and act on it."""
        refs = list(self.running) + ([self.learner_ref] if self.learner_ref is not None else [])
        if not refs:
            time.sleep(timeout)
            return
        ready, _ = self.ray.wait(refs, num_returns=1, timeout=timeout)
        for ref in ready:
            if ref == self.learner_ref:
                self._learner_returned()
            else:
                self._worker_returned(self.running.pop(ref))

    def _worker_returned(self, w: Incarnation) -> None:
        ray = self.ray
        name = f"worker-{w.rank}"
        try:
            w.report = ray.get(w.run_ref)
            w.status = "finished"
            return
        except ray.exceptions.RayActorError as e:
            w.status, why = "died", _first_line(e)
        except ray.exceptions.RayError as e:  # an exception in the worker's code
            w.status, why = "crashed", _first_line(e)
            ray.kill(w.handle)
        if not self.stopping:
            self._poll()  # a worker that lost the server is no reason to start another
        if self.stopping or self.fatal:
            return
        self.rapid[w.rank] = failures_in_a_row(self.rapid.get(w.rank, 0), w.started_at, RAPID_S)
        if not self._restart_allowed(name, self.rapid[w.rank], why, MAX_RAPID_RESTARTS, RAPID_S,
                                     died="failed"):
            return
        self.say(f"{name} {w.status} ({why}); replacing it (restart {w.restart + 1})")
        self._start_worker(w.rank, w.restart + 1)

    def _learner_returned(self) -> None:
        ray = self.ray
        try:
            ray.get(self.learner_ref)
            why = "it returned before the run ended"
        except ray.exceptions.RayError as e:
            why = _first_line(e)
        self.learner_ref = None
        if not self.stopping:
            self.learner_lost = True
            self.fatal = self.fatal or (f"the option learner was lost ({why}); stopping the run "
                                        f"(its last option network is in the final checkpoint)")

    def _call(self, method, *args):
        """A remote call's result, or an exception (RayError, or GetTimeoutError) if it is lost."""
        return self.ray.get(method.remote(*args), timeout=CALL_TIMEOUT_S)

    def _poll(self) -> None:
        """The server's counters and stop flag; a lost server ends the run."""
        if self.ps_lost:
            return
        try:
            values, stop = self._call(self.ps.snapshot)
        except (self.ray.exceptions.RayError, TimeoutError) as e:
            self._lose_server(e)
            return
        self.counters.values = values
        self.stop_seen = self.stop_seen or (bool(stop) and not self.stopping)

    def _lose_server(self, e: Exception) -> None:
        self.ps_lost = True
        age = time.monotonic() - self.last_state_at
        self.fatal = self.fatal or (f"the parameter server was lost ({_first_line(e)}); stopping "
                                    f"the run (the final checkpoint holds the driver's copy of "
                                    f"the parameters from {age:.0f} s before)")

    def _pump(self) -> None:
        """Metric messages into the board; on each log point, refresh the driver's state copy."""
        try:
            messages = self._call(self.sink.drain)
        except (self.ray.exceptions.RayError, TimeoutError) as e:
            self.fatal = self.fatal or f"the metrics sink was lost ({_first_line(e)})"
            return
        q: queue.SimpleQueue = queue.SimpleQueue()
        for msg in messages:
            q.put(msg)
            if msg.get("kind") == Kind.FATAL:
                self._on_fatal(msg)
        self.board.drain(q)
        before = self.board.last_log
        self.board.log_if_due()
        if self.board.last_log != before:
            self._copy_state()

    def _copy_state(self) -> None:
        """The driver's copy of the parameters (server) and option network (learner)."""
        if not self.ps_lost:
            try:
                self.last_state = self._call(self.ps.state)
                self.last_state_at = time.monotonic()
            except (self.ray.exceptions.RayError, TimeoutError) as e:
                self._lose_server(e)
        if self.learner is not None and not self.learner_lost:
            try:
                _, self.last_option = self._call(self.learner.state)
            except (self.ray.exceptions.RayError, TimeoutError):
                pass  # the learner's own ObjectRef says why; the run stops from there

    # --- the end ----------------------------------------------------------------------------
    def _shut_down(self) -> None:
        """Stop every actor, then the final checkpoint (unless non-finite) and TensorBoard."""
        ray = self.ray
        self.stopping = True
        try:
            if self.ps is not None and not self.ps_lost:
                self.ps.request_stop.remote()
            if self.learner is not None and not self.learner_lost:
                self.learner.stop.remote()
            deadline = time.monotonic() + STOP_GRACE_S
            while (self.running or self.learner_ref is not None) and \
                    time.monotonic() < deadline and not self._hurry:
                self._wait_and_handle(0.05)
            for ref, w in list(self.running.items()):
                w.status = "killed at stop"
                ray.kill(w.handle)
            self.running.clear()
            if self.sink is not None:
                self._pump()
            self._poll()
            self._final_checkpoint()
        finally:
            self.board.close(final=True)
            self._write_actors()
            for handle in [w.handle for w in self.incarnations] + [self.learner, self.ps,
                                                                  self.sink]:
                if handle is not None:
                    try:
                        ray.kill(handle)
                    except Exception:  # already gone
                        pass

    def _write_actors(self) -> None:
        """``ray_actors.json``: every actor, its node, and what each worker counted."""
        ray = self.ray

        def node(ref):
            try:
                return ray.get(ref, timeout=1.0)
            except Exception:
                return None

        workers = []
        for w in self.incarnations:
            w.node_id = node(w.node_ref)
            workers.append({"name": f"worker-{w.rank}", "rank": w.rank, "restart": w.restart,
                            "node_id": w.node_id, "status": w.status, **w.report})
        info = {"nodes": {n["NodeID"]: {"address": n.get("NodeManagerAddress"),
                                       "cpus": n.get("Resources", {}).get("CPU"),
                                       "alive": n.get("Alive")} for n in ray.nodes()},
                **{k: node(v) for k, v in self.placement.items()},
                "workers": workers, "counters": self.counters.snapshot()}
        tmp = self.run_dir / (ACTORS_FILE + ".tmp")
        tmp.write_text(json.dumps(info, indent=1))
        os.replace(tmp, self.run_dir / ACTORS_FILE)

    # ------------------------------------------------------------------------------------
    def checkpoint(self, final: bool = False) -> Path | None:
        """The same file as the local backend's: model, optimizer, counters, option network."""
        self._copy_state()
        s = self.last_state
        option = self.last_option if self.ptf else None
        return self.write_checkpoint(s["actor"], s["critic"], s["optimizer"], dict(s["counters"]),
                                     option)

    def save_policy(self, path: Path) -> Path:
        """The latest copy of the global actor as a source-policy file (docs/SOURCES.md)."""
        self.actor.load_state_dict(self.last_state["actor"])
        return self.save_actor(path, self.actor, self.last_state["counters"][Counter.ENV_STEPS])


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A HOST:PORT with nothing listening is one clear line (Ray itself retries for minutes)."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        return  # "auto", or a form Ray resolves itself
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ValueError(f"--ray-address {address}: no Ray cluster answers there "
                         f"({type(e).__name__}: {e}); start one with "
                         f"`ray start --head --port={port}`") from None


def _first_line(e: BaseException) -> str:
    text = str(e).strip()
    return f"{type(e).__name__}: {text.splitlines()[0]}" if text else type(e).__name__
