"""The two seams of the design (docs/DESIGN.md), local flavour: shared memory and queues.

Workers talk to the rest of the run only through a seams object:
- parameters: ``pull_parameters`` (global → local copy) and ``push_gradients`` (Hogwild step);
- transitions: ``push_transitions`` (to the option learner) and ``pull_option_network``;
- plus the global counters, the metrics channel and the stop flag.
A multi-machine backend (e.g. Ray) provides the same methods; the algorithms do not change.
"""
from __future__ import annotations

import queue

import torch
from torch import nn

from a3c_ptf.contract import Counter, Kind
from a3c_ptf.shared import copy_parameters_, flat_view, set_learning_rate
from workers.common import RunContext, process_alive, supervisor_of


class LocalSeams:
    """Seams over one machine's shared memory (the default ``local`` backend); a
    :class:`a3c_ptf.contract.Seams`."""

    def __init__(self, ctx: RunContext):
        self.ctx = ctx
        self._supervisor = supervisor_of(ctx)
        self._param_lists: dict[nn.Module, list] = {}
        self._flat_pairs: dict[tuple, tuple] = {}

    # --- parameters -------------------------------------------------------------------
    def _params(self, module: nn.Module) -> list:
        got = self._param_lists.get(module)
        if got is None:
            got = self._param_lists[module] = list(module.parameters())
        return got

    def pull_parameters(self, actor: nn.Module, critic: nn.Module) -> None:
        """Alg. 1 l. 4: θ′ = θ, θ′_v = θ_v (in place; one copy where both sides are laid out
        flat, a3c_ptf/shared.py ``flatten_parameters_``)."""
        p = self._params
        flat = self._flat_pairs.get((actor, critic))
        if flat is None:
            local = flat_view(p(actor) + p(critic))
            shared = flat_view(p(self.ctx.actor) + p(self.ctx.critic))
            flat = self._flat_pairs[actor, critic] = (
                (local, shared) if local is not None and shared is not None
                and local.shape == shared.shape else ())
        if flat:
            with torch.no_grad():
                flat[0].copy_(flat[1])
            return
        copy_parameters_(p(actor), p(self.ctx.actor))
        copy_parameters_(p(critic), p(self.ctx.critic))

    def push_gradients(self, actor: nn.Module, critic: nn.Module) -> None:
        """Alg. 1 l. 22: apply this update's local gradients to θ, θ_v without a lock."""
        p = self._params
        set_learning_rate(self.ctx.optimizer, self.ctx.config, self.counter)
        self.ctx.optimizer.apply([q.grad for q in p(actor)] + [q.grad for q in p(critic)])

    # --- transitions ------------------------------------------------------------------
    def push_transitions(self, batch: tuple, **counts: int) -> bool:
        """One rollout's transitions to the option learner; drops (and counts) if it is behind.
        ``counts``: the rollout's other counters, added in the same increment (one lock a
        rollout, not two)."""
        try:
            self.ctx.transitions.put_nowait(batch)
        except queue.Full:
            self.add_counters(batches_pushed=1, batches_dropped=1, **counts)
            return False
        self.add_counters(batches_pushed=1, **counts)
        return True

    def option_version(self) -> int:
        return self.ctx.option_store.version

    def pull_option_network(self, net: nn.Module) -> int:
        """Copy the learner's latest published option network; returns its version."""
        return self.ctx.option_store.pull_into(net)

    # --- counters, metrics, stop ------------------------------------------------------
    def counter(self, name: str) -> int:
        return self.ctx.counters.get(name)

    def add_counters(self, **amounts: int) -> None:
        values = self.ctx.counters.add(**amounts)
        every = self.ctx.config.log_every_steps
        if every and amounts.get(Counter.ENV_STEPS):
            # This rollout crossed a multiple of --log-every-steps: the row is labelled with the
            # count right after it, however late the supervisor gets to write it.
            new = values[self.ctx.counters.NAMES.index(Counter.ENV_STEPS)]
            if new // every > (new - amounts[Counter.ENV_STEPS]) // every:
                self.ctx.metrics.put({"kind": Kind.ROW, Counter.ENV_STEPS: int(new)})

    def send(self, message: dict) -> None:
        self.ctx.metrics.put(message)

    def should_stop(self) -> bool:
        """The run is over: stop was requested, the step budget is spent, or the supervisor died."""
        return self.ctx.stop.is_set() or not process_alive(self._supervisor) or \
            self.ctx.config.budget_spent(self.ctx.counters.get)

    def request_stop(self) -> None:
        self.ctx.stop.set()
