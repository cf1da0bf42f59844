"""Hogwild building blocks on shared memory: SharedAdam, gradient hand-over, ParameterStore (SPEC §3, §4).

Everything here must reach the child processes through ``torch.multiprocessing`` (its pickler
sends shared-memory handles); a plain ``pickle`` would copy the tensors instead.
"""
from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import torch
from torch import Tensor, nn

#: A module, or the list of its parameters (cached by the caller in hot loops).
Params = nn.Module | list[Tensor]


class SharedAdam(torch.optim.Adam):
    """Adam whose moments and step counts live in shared memory, the A3C paper's shared statistics (SPEC §3).

    The state is created eagerly (``step`` a float32 scalar tensor, ``exp_avg`` / ``exp_avg_sq``
    zeros) and ``share_memory_()``'d, so every worker that received this object updates the same
    tensors in place, without locks. The parameters themselves must be shared by the caller
    (``module.share_memory()``). ``foreach=True`` by default: the multi-tensor path updates
    every state tensor in place too (what shared memory needs), bit-identical to the single-tensor
    one (tested) and ~80 µs faster per step for the 53-dim actor + critic, once the per-step
    inference is in numpy a sizeable share of a rollout. Concurrent workers may lose an
    increment of ``step`` (Hogwild).
    """

    def __init__(
        self,
        params: Iterable[nn.Parameter] | Iterable[dict[str, Any]],
        lr: float = 3e-4,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        foreach: bool = True,
    ) -> None:
        super().__init__(params, lr=lr, betas=betas, eps=eps, foreach=foreach)
        self._share_state()

    def _share_state(self) -> None:
        """Create any missing state and move every state tensor to shared memory."""
        for group in self.param_groups:
            for p in group["params"]:
                state = self.state[p]
                if "step" not in state:
                    state["step"] = torch.zeros((), dtype=torch.float32)
                elif not isinstance(state["step"], Tensor):  # checkpoints of old torch versions
                    state["step"] = torch.tensor(float(state["step"]), dtype=torch.float32)
                state.setdefault("exp_avg", torch.zeros_like(p, memory_format=torch.preserve_format))
                state.setdefault("exp_avg_sq", torch.zeros_like(p, memory_format=torch.preserve_format))
                for value in state.values():
                    if isinstance(value, Tensor) and not value.is_shared():
                        value.share_memory_()

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Load a checkpoint INTO the existing shared tensors, so already started workers see it too."""
        previous = {p: dict(s) for p, s in self.state.items()}
        super().load_state_dict(state_dict)
        for p, state in self.state.items():
            old = previous.get(p, {})
            for key, value in list(state.items()):
                if not isinstance(value, Tensor):
                    if key != "step":
                        continue
                    value = torch.tensor(float(value), dtype=torch.float32)
                target = old.get(key)
                if isinstance(target, Tensor) and target.shape == value.shape and target.dtype == value.dtype:
                    with torch.no_grad():
                        target.copy_(value)
                    state[key] = target
                else:
                    state[key] = value.clone()
        self._share_state()


def hand_over_gradients(local: Params, shared: Params) -> None:
    """Make each shared parameter's ``.grad`` this update's local gradient (SPEC §3 Hogwild step).

    The shared ``.grad`` is rebound to the local gradient tensor (no copy, no accumulation): the
    classic "set only if None" aliasing piles gradients up across updates on torch ≥ 2.0, whose
    ``zero_grad()`` sets gradients to None. A local gradient that is None makes the shared one None.
    """
    for local_p, shared_p in zip(_params(local), _params(shared), strict=True):
        shared_p.grad = local_p.grad


@torch.no_grad()
def copy_parameters_(dst: Params, src: Params) -> None:
    """In place ``dst ← src`` parameter by parameter (Algorithm 1 line 4: θ′ = θ); cheap in hot loops."""
    dst, src = _params(dst), _params(src)
    if len(dst) != len(src):
        raise ValueError(f"copy_parameters_: {len(dst)} parameters vs {len(src)}")
    torch._foreach_copy_(dst, src)


def _params(x: Params) -> list[Tensor]:
    # Hot loops pass cached lists: nn.Module.parameters() walks the module tree (~10 µs a call).
    return list(x.parameters()) if isinstance(x, nn.Module) else x


class ParameterStore:
    """A versioned copy of a module's parameters in shared memory (SPEC §4: the option network).

    One writer (the option learner) ``publish``es, many readers ``pull_into`` their local copy.
    A seqlock keeps reads whole: the raw sequence number is odd while a publication is being
    written; a reader retries if it saw an odd number or if the number changed during its copy.
    ``version`` counts completed publications (0 = the values given at construction).
    """

    def __init__(self, module: nn.Module) -> None:
        with torch.no_grad():
            self._tensors = [p.detach().clone().share_memory_() for p in module.parameters()]
        self._seq = torch.zeros(1, dtype=torch.int64).share_memory_()

    @property
    def version(self) -> int:
        """Number of completed publications."""
        return int(self._seq[0]) // 2

    def _check(self, module: nn.Module) -> list[nn.Parameter]:
        params = list(module.parameters())
        if [p.shape for p in params] != [t.shape for t in self._tensors]:
            raise ValueError("module's parameter shapes do not match this ParameterStore")
        return params

    @torch.no_grad()
    def publish(self, module: nn.Module) -> int:
        """Copy the module's parameters in and bump the version; returns the new version."""
        params = self._check(module)
        self._seq.add_(1)  # odd: a write is in progress
        for dst, src in zip(self._tensors, params):
            dst.copy_(src)
        self._seq.add_(1)
        return int(self._seq[0]) // 2

    def recover(self) -> bool:
        """After the writer died: end a publication it left half-done; True if there was one.

        A writer killed inside :meth:`publish` leaves the sequence number odd, and then every
        reader waits for a publication that never completes (and a new writer's parity would
        be inverted). Call this only while no writer runs. The values may be torn (part old
        publication, part new: each tensor is one or the other, or itself half-copied); they
        still form a network, and the next writer's first ``publish`` replaces them whole.
        """
        if int(self._seq[0]) % 2 == 0:
            return False
        self._seq.add_(1)  # a new version, so readers re-pull whatever is there now
        return True

    @torch.no_grad()
    def pull_into(self, module: nn.Module, timeout_s: float = 10.0) -> int:
        """Copy the latest complete publication into the module; returns the version read."""
        params = self._check(module)
        deadline = time.monotonic() + timeout_s
        while True:
            before = int(self._seq[0])
            if before % 2 == 0:
                for dst, src in zip(params, self._tensors):
                    dst.copy_(src)
                if int(self._seq[0]) == before:
                    return before // 2
            if time.monotonic() > deadline:
                raise TimeoutError("ParameterStore: the writer has held the store for too long (did it die?)")
            time.sleep(0)
