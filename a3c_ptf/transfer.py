"""The transfer term: f(t), f(β_o, t) and the cross-entropy H(π_o‖π) (SPEC §4; paper §3.4, Eq. 4–6)."""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor
from torch.distributions import Categorical, Distribution, Normal

TRANSFER_WEIGHTS = ("ptf", "time", "constant", "none")

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def f_time(t: float | np.ndarray, c: float = 0.001) -> float | np.ndarray:
    """f(t) = (1 + tanh(3 − c·t)) / 2, the slow decay of transfer (paper appendix, PTF table)."""
    value = (1.0 + np.tanh(3.0 - c * np.asarray(t, dtype=np.float64))) / 2.0
    return float(value) if np.ndim(value) == 0 else value


def transfer_weight(beta_active: Tensor, t: float, mode: str, c: float = 0.001) -> Tensor:
    """Per-step weight of L_H (Eq. 6 and SPEC §4 ablation): ptf f(t)(1−β), time f(t), constant 1, none 0.

    β is detached: the transfer loss trains the actor only, never the termination network.
    """
    if mode not in TRANSFER_WEIGHTS:
        raise ValueError(f"transfer weight mode={mode!r} is unknown; allowed: {TRANSFER_WEIGHTS}")
    beta = beta_active.detach()
    if mode == "ptf":
        return f_time(t, c) * (1.0 - beta)
    if mode == "time":
        return torch.full_like(beta, f_time(t, c))
    if mode == "constant":
        return torch.ones_like(beta)
    return torch.zeros_like(beta)


def cross_entropy_categorical(source_probs: Tensor, logits: Tensor) -> Tensor:
    """H(π_o‖π) = −Σ_a π_o(a|s) log π(a|s) per row [B] (SPEC §4, discrete actions)."""
    return -(source_probs * torch.log_softmax(logits, dim=-1)).sum(-1)


def cross_entropy_gaussian(source_mean: Tensor, source_std: Tensor, mean: Tensor, std: Tensor) -> Tensor:
    """Closed-form H(N_o‖N) = Σ_d log σ + ½log 2π + (σ_o² + (μ_o − μ)²) / (2σ²), per row [B] (SPEC §4)."""
    per_dim = torch.log(std) + _HALF_LOG_2PI + (source_std.pow(2) + (source_mean - mean).pow(2)) / (2.0 * std.pow(2))
    return per_dim.sum(-1)


def transfer_loss(actor_dist: Distribution, source_params: tuple[Tensor, ...], weights: Tensor) -> Tensor:
    """mean_t weight_t · H(π_o‖π)_t with the active option's source held fixed (Algorithm 1 line 18).

    ``source_params`` is ``(probs,)`` or ``(mean, std)`` of the source active at each step.
    """
    weights = weights.detach()
    if isinstance(actor_dist, Categorical):
        (probs,) = source_params
        h = cross_entropy_categorical(probs.detach(), actor_dist.logits)
    elif isinstance(actor_dist, Normal):
        source_mean, source_std = source_params
        h = cross_entropy_gaussian(source_mean.detach(), source_std.detach(), actor_dist.loc, actor_dist.scale)
    else:
        raise TypeError(f"actor_dist of type {type(actor_dist).__name__} is unsupported; allowed: Categorical, Normal")
    return (weights * h).mean()
