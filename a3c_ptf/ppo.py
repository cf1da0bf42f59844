"""The clipped PPO surrogate and its minibatch split (Schulman et al. 2017's L^CLIP; paper Table 3)."""
from __future__ import annotations

from collections.abc import Iterator

import torch
from torch import Tensor


def ppo_loss(
    new_log_probs: Tensor,
    old_log_probs: Tensor,
    advantages: Tensor,
    entropies: Tensor,
    clip: float,
    entropy_coef: float,
    normalize_advantages: bool = True,
) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """(policy_loss, entropy, approx_kl, clipfrac) of PPO-clip; the last three detached.

    policy_loss = −mean(min(r·A, clip(r, 1−ε, 1+ε)·A)) − c_ent·mean(H), r = π_new/π_old;
    approx_kl = mean((r − 1) − log r) (the low-variance estimator); clipfrac = mean(|r − 1| > ε).
    Advantages are normalised per minibatch (zero mean, unit std) when asked and when it holds
    more than one sample.
    """
    advantages = advantages.detach()
    if normalize_advantages and advantages.numel() > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
    log_ratio = new_log_probs - old_log_probs.detach()
    ratio = log_ratio.exp()
    surrogate = torch.min(ratio * advantages, ratio.clamp(1.0 - clip, 1.0 + clip) * advantages)
    mean_entropy = entropies.mean()
    policy_loss = -surrogate.mean() - entropy_coef * mean_entropy
    with torch.no_grad():
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
        clipfrac = ((ratio - 1.0).abs() > clip).float().mean()
    return policy_loss, mean_entropy.detach(), approx_kl, clipfrac


def minibatches(n: int, minibatch_size: int, generator: torch.Generator | None = None) -> Iterator[Tensor]:
    """Index tensors of one epoch: a random permutation of range(n) cut into minibatches."""
    order = torch.randperm(n, generator=generator)
    for start in range(0, n, minibatch_size):
        yield order[start : start + minibatch_size]


def value_loss(values: Tensor, returns: Tensor, coef: float = 0.5) -> Tensor:
    """coef · mean((R − V(s))²) with the GAE returns R held fixed (no value clipping)."""
    return coef * (returns.detach() - values).pow(2).mean()
