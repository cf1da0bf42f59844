"""Hogwild building blocks on shared memory: SharedAdam, gradient hand-over, ParameterStore (Alg. 1 l. 4, 22).

Everything here must reach the child processes through ``torch.multiprocessing`` (its pickler
sends shared-memory handles); a plain ``pickle`` would copy the tensors instead.
"""
from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

#: A module, or the list of its parameters (cached by the caller in hot loops).
Params = nn.Module | list[Tensor]


def _without_dynamo(method):
    """``method`` as written, without the ``torch._disable_dynamo`` wrapper torch gives it."""
    return getattr(method, "__wrapped__", method)


class SharedAdam(torch.optim.Adam):
    """Adam whose moments and step counts live in shared memory, the A3C paper's shared statistics.

    The state is created eagerly (``step`` a float32 scalar tensor, ``exp_avg`` / ``exp_avg_sq``
    zeros) and ``share_memory_()``'d, so every worker that received this object updates the same
    tensors in place, without locks. The parameters themselves must be shared by the caller
    (``module.share_memory()``). Concurrent workers may lose an increment of ``step`` or of a
    moment (Hogwild).

    ``step`` is Adam's update computed from one snapshot of the moments, not torch's in-place
    sequence: that one reads ``exp_avg`` again after taking ``√exp_avg_sq``, so a second worker's
    first gradient for a coordinate could land in m but not yet in v, and the step was then
    ``lr·m/eps`` — a jump of thousands that diverged the critic (seen on CartPole with 2 workers).
    For the same reason (a torn snapshot) the normalised step ``m̂/(√v̂ + eps)`` is clipped to
    ±``MAX_NORMALISED_STEP``: for moments from one history it never exceeds (1 − β1)/√(1 − β2) ·
    (1 − β1²/β2)^−½ ≈ 7.3, so the clip changes nothing else. Same numbers as ``torch.optim.Adam``
    otherwise (tested).

    Parameters laid out flat (:func:`flatten_parameters_`) get their moments and step counts
    laid out flat too, and where the gradients are views of one buffer as well
    (:class:`KeptGradients`) the step runs one op at a time on the whole group.
    """

    #: Above the largest normalised step a consistent Adam state can produce (≈ 7.3, see above).
    MAX_NORMALISED_STEP = 10.0

    # torch wraps these in torch._disable_dynamo, whose first call imports torch._dynamo (1.7 s,
    # sympy with it): the constructor's add_param_group did, in the supervisor before its first
    # child started (else a run's first checkpoint would). The wrapper only keeps torch.compile
    # from tracing them; nothing here is compiled, so the methods as written do the same.
    add_param_group = _without_dynamo(torch.optim.Optimizer.add_param_group)
    state_dict = _without_dynamo(torch.optim.Optimizer.state_dict)

    def __init__(
        self,
        params: Iterable[nn.Parameter] | Iterable[dict[str, Any]],
        lr: float = 3e-4,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
    ) -> None:
        super().__init__(params, lr=lr, betas=betas, eps=eps)
        self._share_state()

    @torch.no_grad()
    def step(self, closure=None):
        """One Adam step from a snapshot of the shared moments (lock-free, Hogwild-safe)."""
        if closure is not None:
            raise ValueError("SharedAdam.step takes no closure")
        self.apply([p.grad for group in self.param_groups for p in group["params"]])

    @torch.no_grad()
    def apply(self, grads: list[Tensor | None]) -> None:
        """:meth:`step` with ``grads`` for the gradients, one per parameter in the groups' order
        (None: that parameter takes no step): a worker's local gradients need no hand-over
        to the shared parameters' ``.grad``. A group laid out flat, with its gradients views
        of one buffer (:class:`KeptGradients`), takes the step one op at a time on the whole
        group (:meth:`_flat_step`)."""
        at = 0
        for index, group in enumerate(self.param_groups):
            count = len(group["params"])
            mine, at = grads[at:at + count], at + count
            flat = self._flat_group(index, group, mine)
            counted = flat is not None
            if counted:
                *tensors, steps = flat
                steps.add_(1.0)
                t = steps.tolist()
                if min(t) == max(t):
                    self._flat_step(*tensors, t[0], *group["betas"], group["lr"], group["eps"])
                    continue
            self._foreach_step(group, mine, counted)

    def _foreach_step(self, group: dict, grads: list[Tensor | None], counted: bool) -> None:
        """The step of the parameters of ``group`` that have a gradient in ``grads``, one
        ``torch._foreach`` op over them at a time (``counted``: their step counts already
        moved)."""
        pairs = [(p, g) for p, g in zip(group["params"], grads) if g is not None]
        if not pairs:
            return
        (beta1, beta2), lr, eps = group["betas"], group["lr"], group["eps"]
        params = [p for p, _ in pairs]
        grads = [g for _, g in pairs]
        states = [self.state[p] for p in params]
        shared_m = [st["exp_avg"] for st in states]
        shared_v = [st["exp_avg_sq"] for st in states]
        steps = [st["step"] for st in states]
        if not counted:
            torch._foreach_add_(steps, 1.0)
        t = [float(x) for x in steps]
        m = torch._foreach_lerp(shared_m, grads, 1 - beta1)  # out of place: our snapshot
        v = torch._foreach_mul(shared_v, beta2)
        torch._foreach_addcmul_(v, grads, grads, 1 - beta2)
        torch._foreach_copy_(shared_m, m)
        torch._foreach_copy_(shared_v, v)
        denom = torch._foreach_sqrt(v)
        torch._foreach_div_(denom, [(1 - beta2 ** k) ** 0.5 for k in t])
        torch._foreach_add_(denom, eps)
        ratio = torch._foreach_div(m, denom)
        torch._foreach_mul_(ratio, [1 / (1 - beta1 ** k) for k in t])  # m̂/(√v̂ + eps)
        torch._foreach_clamp_min_(ratio, -self.MAX_NORMALISED_STEP)
        torch._foreach_clamp_max_(ratio, self.MAX_NORMALISED_STEP)
        torch._foreach_add_(params, ratio, alpha=-lr)

    def _flat_step(self, param: Tensor, exp_avg: Tensor, exp_avg_sq: Tensor, grad: Tensor,
                   t: float, beta1: float, beta2: float, lr: float, eps: float) -> None:
        """:meth:`_foreach_step`'s arithmetic on a group laid out flat, at one step count
        ``t``: one op each, not one per parameter (the same numbers: every op is
        elementwise)."""
        m = torch.lerp(exp_avg, grad, 1 - beta1)
        v = exp_avg_sq.mul(beta2)
        v.addcmul_(grad, grad, value=1 - beta2)
        exp_avg.copy_(m)
        exp_avg_sq.copy_(v)
        denom = v.sqrt_()
        denom.div_((1 - beta2 ** t) ** 0.5).add_(eps)
        ratio = m.div_(denom).mul_(1 / (1 - beta1 ** t))
        ratio.clamp_(-self.MAX_NORMALISED_STEP, self.MAX_NORMALISED_STEP)
        param.add_(ratio, alpha=-lr)

    def _flat_group(self, index: int, group: dict, grads: list[Tensor | None]) -> tuple | None:
        """(θ, m, v, g, step counts) of a parameter group as flat tensors, where the
        parameters, their moments, their step counts and ``grads`` are each consecutive views
        of one tensor (:func:`flatten_parameters_`, :class:`KeptGradients`); None where any
        is not. The group's own layout is found once per process, the gradients' checked
        each step by their addresses."""
        cache = self.__dict__.setdefault("_flat_cache", {})  # not pickled: per process
        kept = cache.get(index)
        if kept is None:
            params = group["params"]
            kept = cache[index] = [flat_view([self.state[p][key] for p in params])
                                   for key in ("exp_avg", "exp_avg_sq", "step")]
            kept[:0] = [flat_view(params)]
            kept += [None, None]  # the gradients' addresses, their flat view
        if any(k is None for k in kept[:4]):  # not ``None in``: a tensor's == is an op
            return None
        first = grads[0]
        if first is None or first._base is None:  # autograd's own gradients are no views
            return None
        try:
            addresses = [g.data_ptr() for g in grads]
        except AttributeError:  # a parameter without a gradient
            return None
        if addresses != kept[4]:
            kept[4], kept[5] = addresses, flat_view(grads)
        if kept[5] is None:
            return None
        return kept[0], kept[1], kept[2], kept[5], kept[3]

    def _share_state(self) -> None:
        """Create any missing state and move every state tensor to shared memory. A group whose
        parameters are laid out flat (:func:`flatten_parameters_`) gets its moments laid out
        flat too, for :meth:`step`'s flat path."""
        self.__dict__.pop("_flat_cache", None)
        for group in self.param_groups:
            fresh = [p for p in group["params"] if "exp_avg" not in self.state[p]]
            if fresh and len(fresh) == len(group["params"]) and flat_view(fresh) is not None:
                steps = torch.zeros(len(fresh), dtype=torch.float32).share_memory_()
                for i, p in enumerate(fresh):
                    self.state[p].setdefault("step", steps[i])
                for key in ("exp_avg", "exp_avg_sq"):
                    moments = [torch.zeros_like(p) for p in fresh]
                    flatten_parameters_(moments, shared=True)
                    for p, moment in zip(fresh, moments, strict=True):
                        self.state[p][key] = moment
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
        """Load a checkpoint INTO the existing shared tensors, so already started workers see it too.

        The moments and step counts come from the checkpoint, the hyperparameters (lr, betas,
        eps) stay this optimizer's, i.e. the run's config: ``--resume RUN --lr X`` steps at X.
        """
        previous = {p: dict(s) for p, s in self.state.items()}
        hyper = [{k: v for k, v in g.items() if k != "params"} for g in self.param_groups]
        _without_dynamo(torch.optim.Optimizer.load_state_dict)(self, state_dict)
        for group, own in zip(self.param_groups, hyper, strict=True):
            group.update(own)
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


def flatten_parameters_(tensors: list[Tensor], shared: bool = False) -> Tensor:
    """Lay ``tensors`` out as consecutive views of one flat tensor, which is returned (in shared
    memory with ``shared``); their values are kept and each tensor's ``.data`` becomes its
    view. Do it before anything keeps a view of them (a numpy sampler, an optimiser)."""
    flat = torch.empty(sum(t.numel() for t in tensors), dtype=tensors[0].dtype)
    if shared:
        flat.share_memory_()
    offset = 0
    with torch.no_grad():
        for t in tensors:
            view = flat[offset:offset + t.numel()].view_as(t)
            view.copy_(t)
            t.data = view
            offset += t.numel()
    return flat


def flat_view(tensors: list[Tensor]) -> Tensor | None:
    """The flat tensor of which ``tensors`` are consecutive contiguous views, in order (as
    :func:`flatten_parameters_` lays them out, in this process or another that was sent
    them); None where they are not."""
    if not tensors:
        return None
    first = tensors[0]
    storage = first.untyped_storage()
    address, dtype = storage.data_ptr(), first.dtype
    start = offset = first.storage_offset()
    for t in tensors:
        if (t.dtype != dtype or not t.is_contiguous() or t.storage_offset() != offset
                or t.untyped_storage().data_ptr() != address):
            return None
        offset += t.numel()
    return torch.empty(0, dtype=dtype).set_(storage, start, (offset - start,))


class KeptGradients:
    """The gradients of ``params`` as views of one flat buffer, kept from update to update.

    Before a backward :meth:`zero_` zeroes the buffer in place and autograd adds into it,
    instead of handing each parameter a fresh tensor. The clipping and the shared Adam then
    take one op each on the buffer (:meth:`clip_`, ``SharedAdam``'s flat path), not one per
    parameter. Use it only where every parameter gets a gradient: one that gets none would
    otherwise take an Adam step on a zero gradient, not none.
    """

    def __init__(self, params: list[Tensor], *groups: int):
        self.params = list(params)
        self.flat = torch.zeros(sum(p.numel() for p in self.params))
        self.views, offset = [], 0
        for p in self.params:
            self.views.append(self.flat[offset:offset + p.numel()].view_as(p))
            offset += p.numel()
        #: The buffer cut after the first ``groups[0]`` parameters, then ``groups[1]`` …, each
        #: a flat slice (the actor's and the critic's, clipped apart).
        self.slices, offset, at = [], 0, 0
        for count in groups:
            size = sum(p.numel() for p in self.params[at:at + count])
            self.slices.append(self.flat[offset:offset + size])
            offset, at = offset + size, at + count

    def zero_(self) -> None:
        """Zero the gradients in place, each parameter's ``.grad`` its view of the buffer."""
        for p, view in zip(self.params, self.views):
            if p.grad is not view:  # set to None (an imitation step) or replaced since
                p.grad = view
        self.flat.zero_()

    def bound(self) -> bool:
        """Whether every ``.grad`` is still its view of the buffer."""
        return all(p.grad is view for p, view in zip(self.params, self.views))

    def clip_(self, index: int, max_norm: float) -> float:
        """Clip slice ``index`` to norm ``max_norm`` as ``torch.nn.utils.clip_grad_norm_``
        does (× max_norm / (norm + 1e-6) where that is below 1); returns its pre-clip norm."""
        grads = self.slices[index]
        norm = float(torch.linalg.vector_norm(grads))
        coef = max_norm / (norm + 1e-6)
        if coef < 1.0:
            grads.mul_(coef)
        return norm


def hand_over_gradients(local: Params, shared: Params) -> None:
    """Make each shared parameter's ``.grad`` this update's local gradient (Alg. 1 l. 22, Hogwild).

    The shared ``.grad`` is rebound to the local gradient tensor (no copy, no accumulation): the
    classic "set only if None" aliasing piles gradients up across updates on torch ≥ 2.0, whose
    ``zero_grad()`` sets gradients to None. A local gradient that is None makes the shared one None.
    """
    for local_p, shared_p in zip(_params(local), _params(shared), strict=True):
        shared_p.grad = local_p.grad


def set_learning_rate(optimizer: torch.optim.Optimizer, config, counter) -> None:
    """Before a step: ``--lr-anneal``'s learning rate at the run's global counts (``counter``).

    Each process holds its own ``param_groups``, so every worker sets it for its own steps; a
    resumed optimizer's saved rate is overwritten too. Nothing is touched with ``none``.
    """
    if config.lr_anneal == "none":
        return
    lr = config.learning_rate(counter)
    for group in optimizer.param_groups:
        group["lr"] = lr


@torch.no_grad()
def copy_parameters_(dst: Params, src: Params) -> None:
    """In place ``dst ← src`` parameter by parameter (Alg. 1 l. 4: θ′ = θ); cheap in hot loops."""
    dst, src = _params(dst), _params(src)
    if len(dst) != len(src):
        raise ValueError(f"copy_parameters_: {len(dst)} parameters vs {len(src)}")
    torch._foreach_copy_(dst, src)


def _params(x: Params) -> list[Tensor]:
    # Hot loops pass cached lists: nn.Module.parameters() walks the module tree (~10 µs a call).
    return list(x.parameters()) if isinstance(x, nn.Module) else x


class ParameterStore:
    """A versioned copy of a module's parameters in shared memory (the option network, for the workers).

    One writer (the option learner) ``publish``es, many readers ``pull_into`` their local copy.
    A seqlock keeps reads whole: the raw sequence number is odd while a publication is being
    written; a reader retries if it saw an odd number or if the number changed during its copy.
    ``version`` counts completed publications (0 = the values given at construction).
    """

    def __init__(self, module: nn.Module) -> None:
        with torch.no_grad():
            self._tensors = [p.detach().clone().share_memory_() for p in module.parameters()]
        self._seq = torch.zeros(1, dtype=torch.int64).share_memory_()
        # Per process, not pickled: each module's (its parameter, the store's) numpy views, and
        # the sequence number's. A worker pulls ~3,000 floats a rollout, where torch's per-call
        # cost dominates: numpy's slice copies and reads took a pull from 16 to 4 µs.
        self._checked: dict[nn.Module, tuple] = {}
        self._seq_view = None

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_checked": {}, "_seq_view": None}

    def _seq_array(self) -> np.ndarray:
        if self._seq_view is None:
            self._seq_view = self._seq.numpy()
        return self._seq_view

    def _seq_now(self) -> int:
        """The raw sequence number."""
        return int(self._seq_array()[0])

    def _bump(self) -> None:
        self._seq_array()[0] += 1  # one writer: no lock

    @property
    def version(self) -> int:
        """Number of completed publications."""
        return self._seq_now() // 2

    def _check(self, module: nn.Module) -> list[tuple[np.ndarray, np.ndarray]]:
        # A reader pulls once per rollout: its parameters are checked once and their views kept,
        # made again if a parameter has moved to other storage since (the option learner's own
        # network does: a3c_ptf/option_steps.py _linear_blocks).
        kept = self._checked.get(module)
        if kept is not None and [p.data_ptr() for p in kept[0]] == kept[1]:
            return kept[2]
        params = list(module.parameters())
        if [p.shape for p in params] != [t.shape for t in self._tensors]:
            raise ValueError("module's parameter shapes do not match this ParameterStore")
        pairs = [(p.detach().numpy(), t.numpy()) for p, t in zip(params, self._tensors)]
        self._checked[module] = (params, [p.data_ptr() for p in params], pairs)
        return pairs

    def publish(self, module: nn.Module) -> int:
        """Copy the module's parameters in and bump the version; returns the new version."""
        pairs = self._check(module)
        self._bump()  # odd: a write is in progress
        for local, shared in pairs:
            shared[...] = local
        self._bump()
        return self._seq_now() // 2

    def recover(self) -> bool:
        """After the writer died: end a publication it left half-done; True if there was one.

        A writer killed inside :meth:`publish` leaves the sequence number odd, and then every
        reader waits for a publication that never completes (and a new writer's parity would
        be inverted). Call this only while no writer runs. The values may be torn (part old
        publication, part new: each tensor is one or the other, or itself half-copied); they
        still form a network, and the next writer's first ``publish`` replaces them whole.
        """
        if self._seq_now() % 2 == 0:
            return False
        self._bump()  # a new version, so readers re-pull whatever is there now
        return True

    def pull_into(self, module: nn.Module, timeout_s: float = 10.0) -> int:
        """Copy the latest complete publication into the module; returns the version read.
        The copy writes the parameters' storage through numpy, which autograd does not see:
        pull before building a graph on them (the workers' copies take no gradient)."""
        pairs = self._check(module)
        deadline = time.monotonic() + timeout_s
        while True:
            before = self._seq_now()
            if before % 2 == 0:
                for local, shared in pairs:
                    local[...] = shared
                if self._seq_now() == before:
                    return before // 2
            if time.monotonic() > deadline:
                raise TimeoutError("ParameterStore: the writer has held the store for too long (did it die?)")
            time.sleep(0)
