"""The A3C loss and gradient clipping (the paper's Alg. 1 l. 17–18 without the PTF term)."""
from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import Tensor


def a3c_loss(
    log_probs: Tensor, entropies: Tensor, values: Tensor, returns: Tensor, entropy_coef: float
) -> tuple[Tensor, Tensor, Tensor]:
    """(policy_loss, value_loss, entropy) of one rollout (Alg. 1 l. 17–18).

    policy_loss = mean(−log π(a|s)·(R − V(s)).detach()) − ρ·mean(H); value_loss = mean((R − V)²);
    entropy = mean(H), detached, for logging. Means, not Alg. 1's sums: under Adam the overall
    scale cancels, the relative weights of the terms are unchanged, and the transfer term
    (Alg. 1 l. 18, ``transfer.py``) is a mean too.
    """
    returns = returns.detach()
    advantages = (returns - values).detach()
    mean_entropy = entropies.mean()
    policy_loss = -(log_probs * advantages).mean() - entropy_coef * mean_entropy
    value_loss = (returns - values).pow(2).mean()
    return policy_loss, value_loss, mean_entropy.detach()


def clip_grad_norm(parameters: Iterable[torch.nn.Parameter], max_norm: float = 10.0) -> float:
    """Clip by the global norm over all given parameters; returns the pre-clip norm (the run's: 10)."""
    return float(torch.nn.utils.clip_grad_norm_(list(parameters), max_norm))
