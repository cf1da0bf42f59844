"""The transfer term: f(t), f(β_o, t) and the cross-entropy H(π_o‖π) (Sec. 4.5, Eq. (7); Alg. 1 l. 18)."""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor
from torch.distributions import Categorical, Distribution, Normal

from a3c_ptf.contract import Counter
from a3c_ptf.options import as_numpy

TRANSFER_WEIGHTS = ("ptf", "time", "constant", "none")

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def f_time(t: float | np.ndarray, c: float = 0.001) -> float | np.ndarray:
    """f(t) = (1 + tanh(3 − c·t)) / 2, the slow decay of transfer (paper Table 4)."""
    if isinstance(t, (int, float)):  # once per rollout: numpy's 0-d machinery costs ~10× math's
        return (1.0 + math.tanh(3.0 - c * t)) / 2.0
    value = (1.0 + np.tanh(3.0 - c * np.asarray(t, dtype=np.float64))) / 2.0
    return float(value) if np.ndim(value) == 0 else value


#: With the ``budget`` clock, t runs from 0 to this over the step budget: f(t) then halves at
#: 3 / (c · BUDGET_CLOCK) of the budget (c = 0.001: at half of it, c = 0.002: at a quarter).
BUDGET_CLOCK = 6000.0


def transfer_time(clock: str, counter, total_steps: int) -> float:
    """The t of f(t): finished episodes or updates (global counts), or ``budget``: env steps
    scaled to 0 … ``BUDGET_CLOCK`` over ``total_steps``, whatever the episode length."""
    if clock == "budget":
        return BUDGET_CLOCK * counter(Counter.ENV_STEPS) / max(total_steps, 1)
    return float(counter(Counter.EPISODES if clock == "episodes" else Counter.UPDATES))


def transfer_weight(beta_active, t: float, mode: str, c: float = 0.001) -> np.ndarray:
    """Per-step weight of L_H (Eq. (7); Sec. 5.4's ablation): ptf f(t)(1−β), time f(t), constant 1, none 0.

    In numpy, float32, from β(s_t, o_t) as an array or a tensor (detached: the transfer loss
    trains the actor only, never the termination network); a rollout's few numbers cost ~10×
    as much in torch.
    """
    if mode not in TRANSFER_WEIGHTS:
        raise ValueError(f"transfer weight mode={mode!r} is unknown; allowed: {TRANSFER_WEIGHTS}")
    beta = as_numpy(beta_active).astype(np.float32, copy=False)
    if mode == "ptf":  # Python floats keep float32 (NEP 50), at less cost than np.float32 scalars
        return (1.0 - beta) * f_time(t, c)
    value = f_time(t, c) if mode == "time" else 1.0 if mode == "constant" else 0.0
    return np.full(beta.shape, value, np.float32)


def cross_entropy_categorical(source_probs: Tensor, logits: Tensor) -> Tensor:
    """H(π_o‖π) = −Σ_a π_o(a|s) log π(a|s) per row [B] (discrete actions)."""
    return -(source_probs * torch.log_softmax(logits, dim=-1)).sum(-1)


def cross_entropy_gaussian(source_mean: Tensor, source_std: Tensor, mean: Tensor, std: Tensor) -> Tensor:
    """Closed-form H(N_o‖N) = Σ_d log σ + ½log 2π + (σ_o² + (μ_o − μ)²) / (2σ²), per row [B]."""
    per_dim = torch.log(std) + _HALF_LOG_2PI + (source_std.pow(2) + (source_mean - mean).pow(2)) / (2.0 * std.pow(2))
    return per_dim.sum(-1)


def transfer_loss(actor_dist: Distribution, source_params: tuple[Tensor, ...], weights: Tensor,
                  std_floor: float = 0.0, imitate_std: bool = True,
                  mean_only: bool = False, mean_limit: float = 1.0) -> Tensor:
    """mean_t weight_t · H(π_o‖π)_t with the active option's source held fixed (Alg. 1 l. 18).

    ``source_params`` is ``(probs,)`` or ``(mean, std)`` of the source active at each step.
    ``std_floor``: a Gaussian source's σ is taken as at least this, so a near-deterministic source
    cannot pull π's σ towards 0, where the cross-entropy's gradient grows as 1/σ².
    ``imitate_std`` False: the source's σ is taken as at least π's own (detached), so imitation
    moves π's mean and never narrows its exploration (σ only widens while the means differ).
    ``mean_limit`` < 1: the source's mean is clamped into [−limit, limit] (sources trained with a
    tanh mean head sit at ±0.98–1 on many states, and imitating that drives π's pre-activation
    past 2.5, where tanh' < 0.03).
    ``mean_only``: π's σ enters as a constant, so the gradient moves π's mean alone, by
    (μ − μ_o)/σ², and a wide source cannot widen π's exploration either.
    """
    weights = weights.detach()
    if isinstance(actor_dist, Categorical):
        (probs,) = source_params
        h = cross_entropy_categorical(probs.detach(), actor_dist.logits)
    elif isinstance(actor_dist, Normal):
        source_mean, source_std = source_params
        source_std = source_std.detach().clamp_min(std_floor) if std_floor else source_std.detach()
        if not imitate_std:
            source_std = torch.maximum(source_std, actor_dist.scale.detach())
        if mean_limit < 1.0:
            source_mean = source_mean.clamp(-mean_limit, mean_limit)
        std = actor_dist.scale.detach() if mean_only else actor_dist.scale
        h = cross_entropy_gaussian(source_mean.detach(), source_std, actor_dist.loc, std)
    else:
        raise TypeError(f"actor_dist of type {type(actor_dist).__name__} is unsupported; allowed: Categorical, Normal")
    return (weights * h).mean()


def transfer_output_gradients(actor_dist: Distribution, source_params: tuple, weights,
                              coef: float = 1.0, std_floor: float = 0.0,
                              imitate_std: bool = True, mean_only: bool = False,
                              mean_limit: float = 1.0) -> tuple[tuple, tuple, float]:
    """(outputs, G, L_H): π's outputs, coef · ∂L_H/∂outputs in closed form (Eq. (7), Alg. 1
    l. 18) and L_H as :func:`transfer_loss` gives it. Back-propagating G from the outputs (one
    more root of the loss's backward, :meth:`TransferTerm.backward` in workers/policy_worker.py)
    adds coef · ∇L_H to the parameters' gradients without a graph for L_H.

    G is computed in one compiled call (a3c_ptf/rollout_kernel.py ``categorical_transfer``,
    ``gaussian_transfer``). Discrete: the outputs are the normalised logits z = log π and
    ∂H/∂z = π − π_o (G's rows sum to 0, so it passes the log-softmax unchanged). Gaussian, per
    dimension: the outputs μ and σ, ∂H/∂μ = (μ − μ_o)/σ² and ∂H/∂σ = 1/σ − (σ_o² + (μ_o −
    μ)²)/σ³ (μ alone with ``mean_only``). G = coef · weight_t / B × those.
    ``source_params``, ``weights`` and the options: as :func:`transfer_loss` (tensors or arrays).
    """
    from a3c_ptf import rollout_kernel  # numba: only the PTF processes import it

    weights = np.ascontiguousarray(as_numpy(weights), dtype=np.float32)
    scale = coef / max(len(weights), 1)
    first, second = output_arrays(actor_dist)
    if isinstance(actor_dist, Categorical):
        (probs,) = source_params
        grads = rollout_kernel.categorical_transfer(first, _rows(probs), weights, scale)
    else:
        source_mean, source_std = (as_numpy(p) for p in source_params)
        if std_floor:
            source_std = np.maximum(source_std, std_floor)
        if not imitate_std:
            source_std = np.maximum(source_std, second)
        if mean_limit < 1.0:
            source_mean = np.clip(source_mean, -mean_limit, mean_limit)
        grads = rollout_kernel.gaussian_transfer(first, second, _rows(source_mean),
                                                 _rows(source_std), weights, scale)
    outputs, roots = output_roots(actor_dist, grads[:-1], mean_only)
    return outputs, roots, float(grads[-1])


_NO_ROWS = np.zeros((0, 0), np.float32)


def output_arrays(actor_dist: Distribution) -> tuple[np.ndarray, np.ndarray]:
    """π's outputs as Eq. (7)'s compiled term takes them (a3c_ptf/rollout_kernel.py
    ``categorical_transfer``, ``gaussian_transfer``): (log π, empty) or (μ, σ), float32 rows."""
    if isinstance(actor_dist, Categorical):  # its logits are normalised: log π
        return _rows(actor_dist.logits.detach()), _NO_ROWS
    if isinstance(actor_dist, Normal):
        return _rows(actor_dist.loc.detach()), _rows(actor_dist.scale.detach())
    raise TypeError(f"actor_dist of type {type(actor_dist).__name__} is unsupported; allowed: Categorical, Normal")


def output_roots(actor_dist: Distribution, grads: tuple, mean_only: bool = False) -> tuple:
    """(π's outputs, L_H's gradient at them as tensors) from the compiled term's arrays
    (:func:`output_arrays`' order): the roots :meth:`TransferTerm.backward` adds to the loss's."""
    if isinstance(actor_dist, Categorical):
        return (actor_dist.logits,), (torch.from_numpy(grads[0]),)
    if mean_only:
        return (actor_dist.loc,), (torch.from_numpy(grads[0]),)
    return (actor_dist.loc, actor_dist.scale), tuple(torch.from_numpy(g) for g in grads)


try:  # the call torch.autograd.backward makes once it has checked each root's gradient
    from torch.autograd.graph import _engine_run_backward
except ImportError:  # another torch than requirements.txt's: the public call, checks and all
    _engine_run_backward = None


def backward_with_roots(loss: Tensor | None, outputs: tuple, grads: tuple) -> None:
    """``loss``'s backward with ``grads`` entering at π's ``outputs`` in the same pass (Alg. 1
    l. 18: the gradient of loss + λ·L_H); ``loss`` None: the outputs' alone.

    Straight into autograd's engine, as ``torch.autograd.backward`` calls it, with the same
    gradients (1 for the loss), so the same numbers. Its per-root check of a given gradient's
    shape imports sympy on first use, ≈ 0.6 s at the start of every PTF worker process (in a
    10 s run, 5 % of its wall time), and costs 4–8 µs an update after; the gradients here are
    :func:`output_roots`' own for these outputs, so the check cannot fail.
    """
    roots, root_grads = (outputs, grads) if loss is None else \
        ((loss, *outputs), (torch.ones_like(loss, memory_format=torch.preserve_format), *grads))
    if _engine_run_backward is None:
        torch.autograd.backward(roots, root_grads)
    else:
        _engine_run_backward(roots, root_grads, False, False, (), allow_unreachable=True,
                             accumulate_grad=True)


def _rows(x) -> np.ndarray:
    """A [B, ·] float32 array in C order, as the compiled term takes it."""
    return np.ascontiguousarray(as_numpy(x), dtype=np.float32)


def transfer_gradients(params: list[Tensor], l_transfer, scale: str,
                       grad_outputs: tuple | None = None) -> tuple[Tensor, ...] | None:
    """∇L_H for :func:`apply_transfer_gradient` or :func:`apply_capped_transfer_gradient`, from
    L_H, or from π's outputs and L_H's gradient at them (``grad_outputs``,
    :func:`transfer_output_gradients`); ``relative`` and ``capped`` only (``absolute`` adds
    λ·∇L_H in the loss's backward instead, as Alg. 1 l. 18 writes it, and gets None).
    ``relative`` makes λ the share of the policy gradient that imitation takes, whatever the
    domain's reward scale (docs/TRANSFER.md). Call before the loss's backward (it keeps the
    graph)."""
    outputs = l_transfer if isinstance(l_transfer, tuple) else (l_transfer,)
    if scale == "absolute" or not any(o.requires_grad for o in outputs):
        return None
    if grad_outputs is None or _engine_run_backward is None:
        return torch.autograd.grad(outputs, params, grad_outputs, retain_graph=True,
                                   allow_unused=True)
    # As torch.autograd.grad calls the engine, without the per-root check that imports sympy
    # (see backward_with_roots): the root gradients are transfer_output_gradients' own.
    return _engine_run_backward(outputs, tuple(grad_outputs), True, False, tuple(params), True,
                                accumulate_grad=False)


def _add_scaled_transfer(params: list[Tensor], grads: tuple[Tensor, ...] | None,
                         scale_of) -> float:
    """Add ``scale_of(‖∇L_PG‖, ‖∇L_H‖)`` × the kept transfer gradient to the policy loss's
    gradients already in ``params``; returns ‖∇L_PG‖ (0 if there is nothing to add)."""
    if grads is None:
        return 0.0
    pairs = [(p, g) for p, g in zip(params, grads) if g is not None and p.grad is not None]
    if not pairs:
        return 0.0
    pg_norm = torch.sqrt(sum(p.grad.pow(2).sum() for p, _ in pairs))
    tr_norm = torch.sqrt(sum(g.pow(2).sum() for _, g in pairs))
    if tr_norm > 0:
        alpha = float(scale_of(pg_norm, tr_norm))
        for p, g in pairs:
            p.grad.add_(g, alpha=alpha)
    return float(pg_norm)


def apply_transfer_gradient(params: list[Tensor], grads: tuple[Tensor, ...] | None, coef: float,
                            weight_mean: float) -> float:
    """``relative`` scale: after the policy loss's backward, add the transfer gradient rescaled to
    ``coef × weight_mean × ‖∇L_PG‖`` (the mean f(β_o, t) keeps Eq. (7)'s schedule; the norm makes
    λ a share of the policy gradient, not a number in the reward's units). Returns ‖∇L_PG‖."""
    return _add_scaled_transfer(params, grads,
                                lambda pg_norm, tr_norm: coef * weight_mean * pg_norm / tr_norm)


def apply_capped_transfer_gradient(params: list[Tensor], grads: tuple[Tensor, ...] | None,
                                   cap: float) -> float:
    """``capped`` scale: after the policy loss's backward, add λ·∇L_H (``grads``, λ and Eq. (7)'s
    weights already in them) as Alg. 1 l. 18 does, shrunk where its norm exceeds ``cap`` ×
    ‖∇L_PG‖ (imitation may lead the policy gradient, never swamp it). Returns ‖∇L_PG‖."""
    return _add_scaled_transfer(params, grads,
                                lambda pg_norm, tr_norm: torch.clamp(cap * pg_norm / tr_norm,
                                                                     max=1.0))
