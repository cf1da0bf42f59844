"""The two seams (docs/DESIGN.md), Ray flavour: a worker's view of the server and the learner.

A worker calls the same methods as on :class:`workers.seams.LocalSeams`; here they are remote
calls to Ray actors, arranged so that a worker makes one blocking round trip per rollout:
- ``push_gradients`` and ``add_counters`` only record; the next ``should_stop`` (or
  ``pull_parameters``) sends the rollout's gradient and counts in one ``ParameterServer.push``,
  whose reply carries the fresh weights, a counters snapshot and the stop flag. The server applies
  the gradient the moment it arrives (A3C, no barrier), so the counts stay exact.
- ``counter`` reads that snapshot plus this worker's unsent counts: it is called per option
  choice and must stay local.
- ``push_transitions`` is fire-and-forget to the option learner, with at most ``max_inflight``
  unacknowledged batches; beyond that the batch is dropped and counted (a slow learner never
  blocks a worker).
- ``option_version`` keeps one ``OptionLearnerActor.pull`` request in flight and collects its
  reply when it has come, so the option network is refreshed without waiting.
- ``send`` batches metric messages to the metrics sink.
"""
from __future__ import annotations

import time
from collections import Counter

import numpy as np
import ray
import torch
from torch import nn

from a3c_ptf.contract import Kind, check_counters

#: Seconds between two metric batches a worker sends to the sink.
SEND_EVERY = 0.25
#: Messages the driver must see at once (a worker asking to stop the run).
URGENT = (Kind.FATAL, Kind.ERROR)


def flat_gradients(params: list[nn.Parameter]) -> tuple[np.ndarray, list[int]]:
    """All gradients as one float32 vector, and the indices of parameters that had none."""
    missing = [i for i, p in enumerate(params) if p.grad is None]
    flat = torch.cat([torch.zeros(p.numel()) if p.grad is None else p.grad.reshape(-1)
                      for p in params])
    return flat.numpy(), missing


def flat_parameters(params) -> np.ndarray:
    """Parameters as one float32 vector (a copy)."""
    with torch.no_grad():
        return torch.cat([p.detach().reshape(-1) for p in params]).numpy().copy()


@torch.no_grad()
def load_flat_(params, flat: np.ndarray) -> None:
    """In place ``params ← flat`` (the vector of :func:`flat_parameters`)."""
    # Arrays Ray hands over are read-only views of its buffers; torch wants writable memory.
    source = torch.from_numpy(np.require(flat, np.float32, "W"))
    offset = 0
    for p in params:
        n = p.numel()
        p.copy_(source[offset:offset + n].view_as(p))
        offset += n
    if offset != source.numel():
        raise ValueError(f"parameter vector of {source.numel()} values for {offset} parameters")


class RaySeams:
    """What an :class:`workers.a3c_worker.A3CWorker` touches, over Ray actor handles; a
    :class:`a3c_ptf.contract.Seams`."""

    def __init__(self, rank: int, config, ps, learner=None, sink=None, max_inflight: int = 1):
        self.rank, self.cfg = rank, config
        self.ps, self.learner, self.sink = ps, learner, sink
        self.max_inflight = max(1, int(max_inflight))
        self._weights, self._counters, self._stop = ray.get(ps.pull.remote())
        self._grads: tuple[np.ndarray, list[int]] | None = None
        self._unsent: Counter = Counter()
        self.sent: Counter = Counter()  # this worker's counts that reached the server
        self.pushes = 0
        self.wait_s = 0.0  # time blocked on the server's replies (the backend's overhead)
        self._inflight: list = []
        self._opt_version, self._opt_flat = (-1, None)
        self._opt_ref = None
        self.learner_lost = False
        if learner is not None:
            self._opt_version, self._opt_flat = ray.get(learner.pull.remote(-1))
        self._messages: list[dict] = []
        self._last_send = time.monotonic()
        self._sink_ref = None

    # --- parameters -------------------------------------------------------------------
    def pull_parameters(self, actor: nn.Module, critic: nn.Module) -> None:
        """θ′ = θ, θ′_v = θ_v from the weights the last push returned (pushing first if due)."""
        self._sync()
        load_flat_(list(actor.parameters()) + list(critic.parameters()), self._weights)

    def push_gradients(self, actor: nn.Module, critic: nn.Module) -> None:
        """Record this update's gradients; they go with the rollout's counts in one call."""
        if self._grads is not None:  # two pushes without a sync in between: send the first
            self._sync()
        self._grads = flat_gradients(list(actor.parameters()) + list(critic.parameters()))

    def _sync(self) -> None:
        """One round trip: the pending gradient and counts out, fresh weights and counters in."""
        if self._grads is None and not self._unsent:
            return
        grads, missing = self._grads if self._grads is not None else (None, [])
        counts = dict(self._unsent)
        t0 = time.perf_counter()
        self._weights, self._counters, self._stop = ray.get(
            self.ps.push.remote(grads, missing, counts))
        self.wait_s += time.perf_counter() - t0
        self.sent.update(counts)
        self.pushes += grads is not None
        self._grads, self._unsent = None, Counter()

    # --- transitions ------------------------------------------------------------------
    def push_transitions(self, batch: tuple, **counts: int) -> bool:
        """Fire-and-forget to the learner; dropped (and counted) if too many are unanswered.
        ``counts``: the rollout's other counters, added with the push's."""
        if self.learner is None or self.learner_lost:
            self.add_counters(batches_pushed=1, batches_dropped=1, **counts)
            return False
        if self._inflight:
            _, self._inflight = ray.wait(self._inflight, num_returns=len(self._inflight),
                                         timeout=0)
        if len(self._inflight) >= self.max_inflight:
            self.add_counters(batches_pushed=1, batches_dropped=1, **counts)
            return False
        self._inflight.append(self.learner.push.remote(batch))
        self.add_counters(batches_pushed=1, **counts)
        return True

    def option_version(self) -> int:
        """The newest option-network version received; asks for a newer one in the background."""
        if self.learner is None or self.learner_lost:
            return self._opt_version
        if self._opt_ref is not None:
            ready, _ = ray.wait([self._opt_ref], timeout=0)
            if ready:
                try:
                    version, flat = ray.get(self._opt_ref)
                except ray.exceptions.RayError:  # the driver sees the loss and ends the run
                    self.learner_lost = True
                    return self._opt_version
                if flat is not None:
                    self._opt_version, self._opt_flat = version, flat
                self._opt_ref = None
        if self._opt_ref is None:
            self._opt_ref = self.learner.pull.remote(self._opt_version)
        return self._opt_version

    def pull_option_network(self, net: nn.Module) -> int:
        """Copy the newest received option network into ``net``; returns its version."""
        if self._opt_flat is not None:
            load_flat_(list(net.parameters()), self._opt_flat)
        return self._opt_version

    # --- counters, metrics, stop ------------------------------------------------------
    def counter(self, name: str) -> int:
        return int(self._counters[name]) + self._unsent.get(name, 0)

    def add_counters(self, **amounts: int) -> None:
        check_counters(amounts)  # the server would only find a typo after the rollout
        self._unsent.update({k: int(v) for k, v in amounts.items() if v})

    def send(self, message: dict) -> None:
        self._messages.append(message)
        if message.get("kind") in URGENT or time.monotonic() - self._last_send >= SEND_EVERY:
            self._send_messages()

    def _send_messages(self) -> None:
        if self._messages and self.sink is not None:
            self._sink_ref = self.sink.put.remote(self._messages)
        self._messages, self._last_send = [], time.monotonic()

    def should_stop(self) -> bool:
        """Stop was requested (by anyone) or the global step budget is spent."""
        self._sync()
        if time.monotonic() - self._last_send >= SEND_EVERY:
            self._send_messages()
        return bool(self._stop) or self.cfg.budget_spent(self.counter)

    def request_stop(self) -> None:
        self._stop = True
        self.ps.request_stop.remote()

    def flush(self) -> None:
        """Deliver everything pending (gradient, counts, messages) and wait until it arrived."""
        self._sync()
        self._send_messages()
        if self._sink_ref is not None:
            ray.get(self._sink_ref)

    def report(self) -> dict:
        """What this worker has added to the global counters (for the driver's bookkeeping)."""
        return {"rank": self.rank, "pushes": self.pushes, "push_wait_s": round(self.wait_s, 3),
                **{k: int(v) for k, v in self.sent.items()}}
