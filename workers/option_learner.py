"""The central option learner process (Alg. 1 l. 19–20, Alg. 2): replay buffer, option values, terminations.

Workers push each rollout's ``(s, a, r, s′, terminated, o, m)`` as one batch into a bounded queue;
this process owns the replay buffer (a numpy ring whose memory is committed as it fills), the
option network, its target copy and their Adam, and publishes the network into shared memory
with a version counter. It never blocks a worker: a full queue makes the worker drop its batch
(counted).

Per arriving batch: the termination update of Eq. (5) on its non-terminal transitions. Then
option-value updates of Alg. 2 on uniform minibatches, at most ``option_update_ratio`` per
transition received since learning started (Alg. 1 l. 19 does one per step). The steps are numpy
(``a3c_ptf/option_steps.py``), the option-value and termination steps compiled by numba where the
network is the paper's (``a3c_ptf/option_kernel.py``, ``--option-kernel``): on 2 cores the
learner's CPU comes out of the workers' share.
"""
from __future__ import annotations

import copy
import os
import queue
import signal
import sys
import threading
import time
import traceback

import numpy as np
import torch

from a3c_ptf.contract import Counter, Kind
from a3c_ptf.networks import build_option_network
from a3c_ptf.option_steps import OptionSteps
from workers.common import RunContext, process_alive, supervisor_of

REPORT_EVERY = 1.0
#: Option-value updates between two looks at the queue, so arriving batches are never left long.
UPDATES_PER_DRAIN = 16
#: The nap of a learner that has caught up. No worker ever waits for it, so a few ms of latency
#: cost nothing, while polling every 0.1 ms took ~15 % of a core in wake-ups on 2 cores.
IDLE_S = 0.003
#: How long a stopping learner may keep learning from the queue: well inside ``STOP_GRACE_S``.
FINISH_S = 0.5


def _replay_columns(capacity: int, obs_dim: int, action_shape: tuple, n_options: int,
                    action_dtype) -> dict[str, tuple[tuple, np.dtype]]:
    """Each column of the ring: its shape and dtype."""
    return {"obs": ((capacity, obs_dim), np.float32),
            "next_obs": ((capacity, obs_dim), np.float32),
            "actions": ((capacity, *action_shape), action_dtype),
            "rewards": ((capacity,), np.float32),
            "terminated": ((capacity,), np.float32),
            "options": ((capacity,), np.int64),
            "masks": ((capacity, n_options), np.float32)}


def replay_bytes(capacity: int, obs_dim: int, action_shape: tuple, n_options: int,
                 action_dtype=np.float32) -> int:
    """The memory a full :class:`ReplayBuffer` holds: what the supervisor checks up front."""
    return sum(int(np.prod(shape)) * np.dtype(dtype).itemsize for shape, dtype in
               _replay_columns(capacity, obs_dim, tuple(action_shape), n_options,
                               action_dtype).values())


class ReplayBuffer:
    """A ring of transitions with their applicability masks, up to ``capacity`` of them."""

    def __init__(self, capacity: int, obs_dim: int, action_shape: tuple, n_options: int,
                 action_dtype=np.float32):
        self.capacity = capacity
        # np.zeros maps untouched pages that the kernel commits a page at a time as the ring
        # fills, so the learner takes transitions from its first second. Writing the whole ring
        # up front (np.full; 0.43 GiB at the default capacity on the grid) took from 0.2 s to
        # seconds on a busy 2-core machine (docs/BENCHMARKS.md), while the workers, which never
        # wait, dropped their batches. A run too big for the machine is refused before it
        # starts instead (workers/resources.py, with replay_bytes).
        for name, (shape, dtype) in _replay_columns(capacity, obs_dim, tuple(action_shape),
                                                    n_options, action_dtype).items():
            setattr(self, name, np.zeros(shape, dtype))
        self.size = 0
        self.cursor = 0

    def add(self, obs, actions, rewards, next_obs, terminated, options, masks) -> None:
        n = len(rewards)
        if self.cursor + n <= self.capacity:  # the usual case: a slice, not a fancy index
            idx = slice(self.cursor, self.cursor + n)
        else:
            idx = (self.cursor + np.arange(n)) % self.capacity
        self.obs[idx] = obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.next_obs[idx] = next_obs
        self.terminated[idx] = terminated
        self.options[idx] = options
        self.masks[idx] = masks
        self.cursor = (self.cursor + n) % self.capacity
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, batch)
        # take, not fancy indexing: the same rows at a third of the cost for the 2-D columns
        return {k: getattr(self, k).take(idx, 0) for k in
                ("obs", "rewards", "next_obs", "terminated", "options", "masks")}


def learner_process_setup() -> None:
    """The learner process's CPU settings (``benchmarks/option_learner.py`` takes them too).

    Denormals are flushed to zero: Adam's first moment of a weight whose gradient stays 0 (a
    dead ReLU unit's) decays into the denormal range and stays there (0.9 × a few ulps rounds
    back to itself), and every numpy call over the moments then runs ~5× slower (measured:
    69 against 13 µs an Adam step). The values flushed are below 1.2e-38, far below any
    parameter's rounding; this process runs nothing else.
    """
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)


def run_option_learner(ctx: RunContext, restart: int = 0) -> None:
    """Process entry point."""
    learner_process_setup()
    if ctx.config.learner_nice:
        os.nice(ctx.config.learner_nice)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the supervisor's to handle
    try:
        OptionLearner(ctx, restart, compile_in_background=True).run()
    except KeyboardInterrupt:
        pass
    except Exception as e:
        ctx.metrics.put({"kind": Kind.ERROR, "who": "option learner",
                         "error": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc()})
        raise


class OptionLearner:
    """The option module's learning (Algorithm 2, Eq. (5)), sized by the run context's shapes."""

    def __init__(self, ctx: RunContext, restart: int = 0, compile_in_background: bool = False):
        self.ctx, self.cfg = ctx, ctx.config
        cfg = self.cfg
        seed = cfg.seed + 7919 + 1_000_003 * restart
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.net = build_option_network(cfg, ctx.obs_dim, ctx.n_options)
        # A restart continues from the last published parameters (the replay is lost).
        ctx.option_store.pull_into(self.net)
        self.target = copy.deepcopy(self.net)
        for p in self.target.parameters():
            p.requires_grad_(False)
        caps = cfg.algo == "caps"  # Deep-CAPS has its own option hyper-parameters (Table 1)
        self.steps = OptionSteps(self.net, self.target, lr=cfg.caps_lr if caps else cfg.option_lr,
                                 separate_optimizers=cfg.option_separate_adam)
        capacity = cfg.caps_replay_capacity if caps else cfg.replay_capacity
        self.buffer = ReplayBuffer(capacity, ctx.obs_dim, tuple(ctx.action_shape), ctx.n_options,
                                   np.int64 if ctx.discrete else np.float32)
        self.received = 0
        self.received_at_start = None
        self.updates = 0
        self.stats = {"q_loss": 0.0, "termination_loss": 0.0, "n_q": 0, "n_term": 0}
        self.changed = False  # updated since the last publication
        self.last_report = time.monotonic()
        self.updates_at_report = 0
        self.received_at_report = 0
        self.held = []  # --termination-batch: (s′, o) of arrived transitions not yet stepped on
        self.n_held = 0
        # The compiled option-value step, once loaded; until then (and where it does not apply)
        # the numpy step. numba compiles on a fresh checkout for ~8 s and loads its cache in
        # ~1 s: in a process, in a thread of its own while the numpy step learns; in --serial,
        # before the first update, so that a seed's run is the same every time.
        self.compiled = None
        if cfg.option_kernel == "numba" and not cfg.double_max:
            if compile_in_background:
                threading.Thread(target=self._load_compiled, name="option-kernel",
                                 daemon=True).start()
            else:
                self._load_compiled()

    def _load_compiled(self) -> None:
        try:
            from a3c_ptf.option_kernel import CompiledValueStep
        except ImportError as e:  # numba is in requirements.txt; a hand-made env may lack it
            print(f"option learner: no compiled option-value step ({e}); the numpy step runs "
                  f"(pip install -r requirements.txt, or --option-kernel numpy)",
                  file=sys.stderr, flush=True)
            return
        if CompiledValueStep.supports(self.steps):
            return  # another option network (e.g. the authors' preset): the numpy step
        step = CompiledValueStep(self.steps)
        try:
            step.warm_up(self.cfg.option_batch, self.ctx.n_options)
        except Exception as e:  # numba cannot compile here (e.g. no scipy for np.dot)
            first = str(e).splitlines()[0] if str(e) else ""
            print(f"option learner: the compiled option-value step did not compile "
                  f"({type(e).__name__}: {first}); the numpy step runs (--option-kernel numpy "
                  f"skips the try)", file=sys.stderr, flush=True)
            return
        self.compiled = step

    @property
    def learning(self) -> bool:
        return self.received_at_start is not None

    def run(self) -> None:
        supervisor = supervisor_of(self.ctx)
        while not self.ctx.stop.is_set() and process_alive(supervisor):
            if not self.step():
                time.sleep(IDLE_S)
            self.report_if_due()
        self.finish()

    def step(self, max_updates: float = UPDATES_PER_DRAIN) -> bool:
        """One turn (the process's loop and ``--serial``): the waiting batches in (Eq. (5) on
        each), up to ``max_updates`` option-value updates (Alg. 2), publish; False: idle."""
        got = self.drain()
        did = self.update_values(max_updates)
        self.publish_if_changed()  # not per batch: every new version costs each worker a pull
        return bool(got or did)

    def finish(self, seconds: float = FINISH_S) -> None:
        """On stop: learn from what is still queued (briefly), so a short run's report is real."""
        deadline = time.monotonic() + seconds
        self.drain(timeout=0.05)  # a batch still in a queue's feeder thread
        while self.drain() or self.update_values(UPDATES_PER_DRAIN):
            if time.monotonic() > deadline:
                break
        self.publish_if_changed()
        self.report_if_due(force=True)  # what a short run learned still reaches the board

    def drain(self, timeout: float = 0.0) -> int:
        """Move every waiting batch into the buffer (termination update on each); count them."""
        got = 0
        received = self.received
        while True:
            try:
                batch = self.ctx.transitions.get(timeout=timeout) if timeout and not got else \
                    self.ctx.transitions.get_nowait()
            except queue.Empty:
                break
            self.receive(*batch, count=False)
            got += 1
        if got:  # one locked add per drain, not per batch
            self.ctx.counters.add(transitions_received=self.received - received)
        return got

    def receive(self, obs, actions, rewards, next_obs, terminated, options, masks,
                count: bool = True) -> None:
        """One batch into the buffer, and Eq. (5) on it once learning has started; ``count``
        False: :meth:`drain` adds it to ``transitions_received`` with the others."""
        self.buffer.add(obs, actions, rewards, next_obs, terminated, options, masks)
        n = len(rewards)
        self.received += n
        if count:
            self.ctx.counters.add(transitions_received=n)
        if not self.learning and self.buffer.size >= self.cfg.learning_starts:
            self.received_at_start = self.received - n  # the batch that starts learning counts
            start = Counter.LEARNING_START_EPISODE
            if self.ctx.counters.get(start) < 0:  # not after a restart
                self.ctx.counters.set(start, self.ctx.counters.get(Counter.EPISODES))
        if self.learning:
            self.update_termination(next_obs, terminated, options)

    def publish_if_changed(self) -> None:
        if self.changed:
            self.ctx.option_store.publish(self.net)
            self.changed = False

    def update_termination(self, next_obs, terminated, options) -> None:
        """Eq. (5) on the arriving non-terminal transitions: one gradient step on the batch (or,
        with ``--termination-batch N``, on the batches held until N have come), or
        (``--termination-updates transition``) one per transition, as Alg. 1 l. 19–20."""
        keep = terminated < 0.5
        if not keep.any():
            return
        next_obs = np.asarray(next_obs[keep], np.float32)
        options = np.asarray(options[keep])
        if self.cfg.termination_batch and self.cfg.termination_updates == "batch":
            self.held.append((next_obs, options))
            self.n_held += len(options)
            if self.n_held < self.cfg.termination_batch:
                return
            next_obs = np.concatenate([o for o, _ in self.held])
            options = np.concatenate([o for _, o in self.held])
            self.held, self.n_held = [], 0
        if self.cfg.termination_updates == "transition":
            batches = [(next_obs[i:i + 1], options[i:i + 1]) for i in range(len(options))]
        else:
            batches = [(next_obs, options)]
        step = self.compiled.termination if self.compiled else self.steps.termination_step
        for obs_b, opt_b in batches:
            self.stats["termination_loss"] += step(obs_b, opt_b, self.cfg.xi_value)
            self.stats["n_term"] += 1
        self.changed = True

    def update_values(self, max_updates: float) -> int:
        """Alg. 2 on uniform minibatches, within the update budget; returns updates done."""
        if not self.learning:
            return 0
        budget = self.cfg.option_update_ratio * (self.received - self.received_at_start)
        done = 0
        cfg = self.cfg
        value_step = self.compiled or self.steps.value_step
        while done < max_updates and self.updates < budget:
            b = self.buffer.sample(cfg.option_batch, self.rng)
            loss = value_step(b["obs"], b["rewards"], b["next_obs"], b["terminated"], b["masks"],
                              cfg.gamma, cfg.double_max)
            self.changed = True
            self.updates += 1
            done += 1
            self.stats["q_loss"] += loss
            self.stats["n_q"] += 1
            if self.updates % cfg.target_update == 0:
                self.target.load_state_dict(self.net.state_dict())
        if done:
            self.ctx.counters.add(option_updates=done)
        return done

    def report_if_due(self, force: bool = False, every: float = REPORT_EVERY) -> None:
        """The summary, once ``every`` seconds (0, ``--serial``: now, so rows are by steps)."""
        now = time.monotonic()
        dt = now - self.last_report
        if dt < every and not (force and (self.stats["n_q"] or self.stats["n_term"])):
            return
        s = self.stats
        d_updates = self.updates - self.updates_at_report
        d_received = self.received - self.received_at_report
        try:
            backlog = self.ctx.transitions.qsize()
        except NotImplementedError:  # macOS has no qsize
            backlog = -1
        self.ctx.metrics.put({
            "kind": Kind.OPTION,
            "q_loss": s["q_loss"] / s["n_q"] if s["n_q"] else None,
            "termination_loss": s["termination_loss"] / s["n_term"] if s["n_term"] else None,
            "updates_per_s": d_updates / dt if dt > 0 else 0.0,
            "updates_per_transition": d_updates / d_received if d_received else 0.0,
            "queue_backlog": backlog,
            "buffer_size": self.buffer.size,
            "version": self.ctx.option_store.version,
            "compiled_step": float(self.compiled is not None),  # TensorBoard: option/compiled_step
        })
        self.stats = {"q_loss": 0.0, "termination_loss": 0.0, "n_q": 0, "n_term": 0}
        self.last_report, self.updates_at_report, self.received_at_report = now, self.updates, \
            self.received
