"""The Ray actors of a run: parameter server, option learner, metrics sink, and the A3C workers.

Plain classes (the driver wraps them with ``ray.remote``), so their logic is testable in one
process. Each builds what it needs from the run's config dict; none touches the file system but
the worker's copy of the source-policy files.
"""
from __future__ import annotations

import os
import queue
import shutil
import signal
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import torch

from a3c_ptf import contract
from a3c_ptf.config import Config
from a3c_ptf.networks import OptionNetwork, build_option_network
from a3c_ptf.shared import SharedAdam, flatten_parameters_, set_learning_rate
from cluster.seams import flat_parameters, load_flat_
from workers.common import SharedCounters, build_models

#: Seconds between two batches of the option learner's counter increments to the server.
COUNTS_EVERY = 0.2


def _quiet_child() -> None:
    """One torch thread per actor; Ctrl-C belongs to the driver (as for the local children)."""
    torch.set_num_threads(1)
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread (a threaded actor): nothing to do
        pass


def node_id() -> str:
    """The Ray node this process runs on."""
    import ray

    return ray.get_runtime_context().get_node_id()


def initial_counters() -> dict[str, int]:
    counters = dict.fromkeys(SharedCounters.NAMES, 0)
    counters[contract.Counter.LEARNING_START_EPISODE] = -1
    return counters


class ParameterServer:
    """The global actor, critic and Adam; applies each gradient the moment it arrives.

    Also the run's exact global counters and its stop flag. Ray runs one call at a time on it, so
    a push (gradient + counts) is atomic and every reply is a consistent snapshot.
    """

    def __init__(self, config: dict, observation_space, action_space, state: dict | None = None):
        _quiet_child()
        cfg = Config.from_dict(config)
        self.actor, self.critic = build_models(cfg, observation_space, action_space)
        self.params = list(self.actor.parameters()) + list(self.critic.parameters())
        flatten_parameters_(self.params)  # a pushed gradient then takes Adam's flat step
        # SharedAdam in one process is plain Adam, with the same state-dict layout as the local
        # backend's, so a checkpoint resumes on either backend.
        self.optimizer = SharedAdam(self.params, lr=cfg.lr)
        self.config = cfg
        self.counters = initial_counters()
        state = state or {}
        if "actor" in state:
            self.actor.load_state_dict(state["actor"])
            self.critic.load_state_dict(state["critic"])
        if state.get("optimizer"):
            self.optimizer.load_state_dict(state["optimizer"])
        self.counters.update({k: int(v) for k, v in state.get("counters", {}).items()
                              if k in self.counters})
        self.stop = False
        self.applied = 0
        self.busy_s = 0.0  # time spent applying gradients (for the throughput figure)

    def _reply(self) -> tuple:
        return flat_parameters(self.params), dict(self.counters), self.stop

    def push(self, grads: np.ndarray | None, missing: list[int], counts: dict) -> tuple:
        """Apply one worker's gradient (None: counts only); returns (weights, counters, stop)."""
        t0 = time.perf_counter()
        if grads is not None:
            flat = torch.from_numpy(np.require(grads, np.float32, "W"))
            views, offset = [], 0
            for i, p in enumerate(self.params):
                n = p.numel()
                views.append(None if i in missing else flat[offset:offset + n].view_as(p))
                offset += n
            set_learning_rate(self.optimizer, self.config, self.counters.__getitem__)
            self.optimizer.apply(views)
            self.applied += 1
        for k, v in counts.items():
            self.counters[k] += int(v)
        self.busy_s += time.perf_counter() - t0
        return self._reply()

    def pull(self) -> tuple:
        return self._reply()

    def node_id(self) -> str:
        return node_id()

    def add_counters(self, counts: dict) -> None:
        for k, v in counts.items():
            self.counters[k] += int(v)

    def mark_learning_start(self) -> int:
        """Record the episode at which option learning started (kept across learner restarts)."""
        start, episodes = contract.Counter.LEARNING_START_EPISODE, contract.Counter.EPISODES
        if self.counters[start] < 0:
            self.counters[start] = self.counters[episodes]
        return self.counters[start]

    def snapshot(self) -> tuple[dict, bool]:
        return dict(self.counters), self.stop

    def stats(self) -> dict:
        """Pushes applied, seconds spent applying them, and this process's CPU seconds."""
        return {"applied": self.applied, "busy_s": self.busy_s, "cpu_s": time.process_time()}

    def request_stop(self) -> None:
        self.stop = True

    def state(self) -> dict:
        """Everything a checkpoint needs from here (copies)."""
        return {"actor": {k: v.detach().clone() for k, v in self.actor.state_dict().items()},
                "critic": {k: v.detach().clone() for k, v in self.critic.state_dict().items()},
                "optimizer": _clone(self.optimizer.state_dict()),
                "counters": dict(self.counters)}


def _clone(obj):
    """A deep copy of a state dict's tensors (they would otherwise be read while Adam writes)."""
    if isinstance(obj, torch.Tensor):
        return obj.detach().clone()
    if isinstance(obj, dict):
        return {k: _clone(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_clone(v) for v in obj]
    return obj


class MetricsSink:
    """Workers' and the learner's metric messages, until the driver collects them."""

    def __init__(self):
        self.messages: list[dict] = []

    def put(self, messages: list[dict]) -> None:
        self.messages.extend(messages)

    def drain(self) -> list[dict]:
        out, self.messages = self.messages, []
        return out

    def node_id(self) -> str:
        return node_id()


# --- the option learner --------------------------------------------------------------------
class VersionedWeights:
    """The learner's publication: the option network as one vector and its version number."""

    def __init__(self, net: torch.nn.Module):
        self._published = (0, flat_parameters(net.parameters()))

    @property
    def version(self) -> int:
        return self._published[0]

    def publish(self, net: torch.nn.Module) -> int:
        version = self._published[0] + 1
        self._published = (version, flat_parameters(net.parameters()))  # one atomic rebinding
        return version

    def pull_into(self, net: torch.nn.Module, timeout_s: float = 0.0) -> int:
        version, flat = self._published
        load_flat_(list(net.parameters()), flat)
        return version

    def get(self, known: int) -> tuple[int, np.ndarray | None]:
        """(version, weights), or (version, None) if the caller already has this version."""
        version, flat = self._published
        return version, (None if version == known else flat)


class _RemoteCounters:
    """The learner's view of the global counters: increments batched to the server."""

    def __init__(self, ps):
        self.ps = ps
        self._pending: Counter = Counter()
        self._lock = threading.Lock()  # pushes (other threads) count drops too
        self._last = time.monotonic()

    def add(self, **amounts: int) -> None:
        with self._lock:
            self._pending.update(amounts)
            due = time.monotonic() - self._last >= COUNTS_EVERY
        if due:
            self.flush()

    def flush(self, wait: bool = False) -> None:
        with self._lock:
            pending, self._pending, self._last = dict(self._pending), Counter(), time.monotonic()
        if pending:
            ref = self.ps.add_counters.remote(pending)
            if wait:
                import ray

                ray.get(ref)

    def get(self, name: str) -> int:
        import ray

        counters, _ = ray.get(self.ps.snapshot.remote())
        return int(counters[name])

    def set(self, name: str, value: int) -> None:
        if name != "learning_start_episode":
            raise ValueError(f"the learner only sets learning_start_episode (not {name})")
        import ray

        ray.get(self.ps.mark_learning_start.remote())


class _RemoteMetrics:
    """The learner's metric messages (about one a second) go straight to the sink."""

    def __init__(self, sink):
        self.sink = sink

    def put(self, message: dict) -> None:
        if self.sink is not None:
            self.sink.put.remote([message])


class _LearnerContext:
    """The part of :class:`workers.common.RunContext` that :class:`OptionLearner` reads."""

    def __init__(self, config: Config, n_options: int, net: OptionNetwork, ps, sink,
                 obs_dim: int, action_shape: tuple, discrete: bool):
        self.config = config
        self.n_options = n_options
        self.obs_dim, self.action_shape, self.discrete = obs_dim, tuple(action_shape), discrete
        self.option_store = VersionedWeights(net)
        self.counters = _RemoteCounters(ps)
        self.metrics = _RemoteMetrics(sink)
        self.stop = threading.Event()
        self.transitions: queue.Queue = queue.Queue(maxsize=config.option_queue_size)


class OptionLearnerActor:
    """:class:`workers.option_learner.OptionLearner`, fed by ``push`` and read through ``pull``.

    Run as a threaded actor: ``run`` occupies one thread with the learner's own loop while other
    threads take pushes (into a bounded queue; a full queue drops and counts) and pulls.
    """

    def __init__(self, config: dict, n_options: int, obs_dim: int, action_shape: tuple,
                 discrete: bool, option_state: dict | None, ps, sink):
        from workers.option_learner import OptionLearner

        _quiet_child()
        cfg = Config.from_dict(config)
        if getattr(cfg, "learner_nice", 0):  # as the local learner: the workers' CPU first
            os.nice(cfg.learner_nice)  # this process is the learner's alone (one actor each)
        net = build_option_network(cfg, obs_dim, n_options)
        if option_state:
            net.load_state_dict(option_state)
        self.obs_dim = obs_dim
        self.ctx = _LearnerContext(cfg, n_options, net, ps, sink, obs_dim, action_shape, discrete)
        self.learner = OptionLearner(self.ctx, compile_in_background=True)

    def push(self, batch: tuple) -> bool:
        try:
            self.ctx.transitions.put_nowait(batch)
        except queue.Full:
            self.ctx.counters.add(batches_dropped=1)
            return False
        return True

    def pull(self, known_version: int) -> tuple[int, np.ndarray | None]:
        return self.ctx.option_store.get(known_version)

    def node_id(self) -> str:
        return node_id()

    def state(self) -> tuple[int, dict]:
        """The latest published option network as a state dict (for checkpoints)."""
        net = build_option_network(self.ctx.config, self.obs_dim, self.ctx.n_options)
        version = self.ctx.option_store.pull_into(net)
        return version, {k: v.detach().clone() for k, v in net.state_dict().items()}

    def run(self) -> dict:
        """The learner's loop until ``stop``; then its last counts reach the server."""
        try:
            self.learner.run()
        finally:
            self.ctx.counters.flush(wait=True)
        return {"updates": self.learner.updates, "received": self.learner.received}

    def stop(self) -> None:
        self.ctx.stop.set()


# --- an A3C / PTF-A3C worker ---------------------------------------------------------------
class RayWorker:
    """``A3CWorker(rank, config, sources, RaySeams(...), restart).run()`` in a Ray actor."""

    def __init__(self, rank: int, config: dict, sources: list[tuple[str, bytes]], ps, learner,
                 sink, restart: int = 0, max_inflight: int = 1):
        from cluster.seams import RaySeams
        from workers.a3c_worker import A3CWorker

        _quiet_child()
        cfg = Config.from_dict(config)
        # The source files travel as bytes, so a node needs none of the driver's paths.
        self._dir = Path(tempfile.mkdtemp(prefix="a3c_ptf_sources_"))
        paths = []
        for i, (name, blob) in enumerate(sources):
            (self._dir / str(i)).mkdir()
            path = self._dir / str(i) / name
            path.write_bytes(blob)
            paths.append(str(path))
        self.seams = RaySeams(rank, cfg, ps, learner, sink, max_inflight)
        self.worker = A3CWorker(rank, cfg, paths, self.seams, restart)

    def node_id(self) -> str:
        return node_id()

    def run(self) -> dict:
        """Train until the budget is spent or the run stops; returns what this worker counted."""
        try:
            self.worker.run()
            self.seams.flush()
            return self.seams.report()
        finally:
            shutil.rmtree(self._dir, ignore_errors=True)
