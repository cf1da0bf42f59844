"""The option equations in torch with autograd: the oracle the numpy forms that run
(``a3c_ptf/option_steps.py``) are checked against, step after step with ``torch.optim.Adam``.

Written as the equations read — U of Eq. (3), Algorithm 2's loss, Eq. (5)'s surrogate, the ξ
rules — and differentiated by torch, so that they share no code with the hand-written backward.
"""
from __future__ import annotations

import torch
from torch import Tensor

from a3c_ptf.options import XI_ADAPTIVE, XI_RELATIVE


def option_value_upon_arrival(
    q_target_next: Tensor, beta_next: Tensor, q_online_next: Tensor | None = None, double_max: bool = False
) -> Tensor:
    """Eq. (3): U(s′,o) = (1 − β(s′,o))·Q′(s′,o) + β(s′,o)·max_o′ Q′(s′,o′), [B, n], no gradient.

    With ``double_max`` the max term is Q′(s′, argmax_o′ Q(s′,o′)) with the online Q (the authors'
    double-DQN variant).
    """
    with torch.no_grad():
        q_target_next = q_target_next.detach()
        beta_next = beta_next.detach()
        if double_max:
            if q_online_next is None:
                raise ValueError("double_max=True needs q_online_next (the online network's Q(s′,·))")
            best = q_online_next.detach().argmax(dim=-1, keepdim=True)
            max_term = q_target_next.gather(-1, best)
        else:
            max_term = q_target_next.max(dim=-1, keepdim=True).values
        return (1.0 - beta_next) * q_target_next + beta_next * max_term


def option_value_loss(
    q: Tensor, rewards: Tensor, terminated: Tensor, masks: Tensor, upon_arrival: Tensor, gamma: float
) -> Tensor:
    """Alg. 2 l. 5–6: y = r + γ(1 − terminated)·U; loss = Σ_b Σ_o m_{b,o}(y_{b,o} − Q_{b,o})² / B."""
    not_done = 1.0 - terminated.to(q.dtype)
    y = rewards.to(q.dtype)[:, None] + gamma * not_done[:, None] * upon_arrival.detach()
    return (masks.to(q.dtype) * (y - q).pow(2)).sum() / q.shape[0]


def option_advantage(q_next: Tensor, options: Tensor) -> Tensor:
    """A(s′,o) = Q(s′,o) − max_o′ Q(s′,o′) per row [B] (after Eq. (4)); 0 for the best option."""
    q_next = q_next.detach()
    q_active = q_next.gather(1, options.long()[:, None]).squeeze(1)
    return q_active - q_next.max(dim=1).values


def termination_loss(beta_next_active: Tensor, q_next: Tensor, options: Tensor, xi: float | Tensor) -> Tensor:
    """Surrogate mean(β(s′,o)·(A(s′,o) + ξ)) whose gradient step is Eq. (5).

    A descent step θ ← θ − α∂loss/∂θ is θ_β ← θ_β − α/B Σ ∂β(s′,o)/∂θ_β·(A + ξ): it lowers β for
    the best option (A = 0, ξ > 0) and raises it for one worse by more than ξ. The caller drops
    transitions that terminated; an empty batch gives a zero loss.
    """
    if beta_next_active.numel() == 0:
        return beta_next_active.sum()
    weight = (option_advantage(q_next, options) + xi).detach()
    return (beta_next_active * weight).mean()


def relative_xi(q_next: Tensor, fraction: float = XI_RELATIVE) -> Tensor:
    """ξ of Eq. (5) per row [B]: ``fraction`` × mean_o |Q(s′, o)|."""
    return fraction * q_next.detach().abs().mean(dim=1)


def adaptive_xi(q_next: Tensor, scale: float = XI_ADAPTIVE) -> Tensor:
    """The authors' ξ of Eq. (5): scale × (largest − second-largest option value) per row [B];
    0 when n = 1."""
    q_next = q_next.detach()
    if q_next.shape[1] < 2:
        return torch.zeros(q_next.shape[0], dtype=q_next.dtype)
    top2 = q_next.topk(2, dim=1).values
    return scale * (top2[:, 0] - top2[:, 1])
