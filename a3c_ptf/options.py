"""The option module: U (Eq. (3)), option values (Alg. 2), termination (Eq. (5)), ε-greedy, masks.

These torch functions are the reference, checked by hand in the tests; the option learner runs
their numpy translation with a hand-written backward (``a3c_ptf/option_steps.py``), which a test
holds equal to autograd on these.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor


def option_value_upon_arrival(
    q_target_next: Tensor, beta_next: Tensor, q_online_next: Tensor | None = None, double_max: bool = False
) -> Tensor:
    """Eq. (3): U(s′,o) = (1 − β(s′,o))·Q′(s′,o) + β(s′,o)·max_o′ Q′(s′,o′), [B, n], no gradient.

    With ``double_max`` the max term is Q′(s′, argmax_o′ Q(s′,o′)) with the online Q (the authors'
    double-DQN variant, ``--double-max``).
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
    """A(s′,o) = Q(s′,o) − max_o′ Q(s′,o′) per row [B] (paper, after Eq. (4)); 0 for the best option."""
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


#: ``--xi relative``: ξ is this fraction of the mean |option value| at s′ (the paper's 0.001 for
#: values of about 1), so that it stays below the option-value gaps at any reward scale.
XI_RELATIVE = 0.001


def relative_xi(q_next: Tensor, fraction: float = XI_RELATIVE) -> Tensor:
    """ξ per row [B]: ``fraction`` × mean_o |Q(s′, o)|."""
    return fraction * q_next.detach().abs().mean(dim=1)


def adaptive_xi(q_next: Tensor, scale: float = 0.8) -> Tensor:
    """The authors' ξ: scale × (largest − second-largest option value) per row [B]; 0 when n = 1."""
    q_next = q_next.detach()
    if q_next.shape[1] < 2:
        return torch.zeros(q_next.shape[0], dtype=q_next.dtype)
    top2 = q_next.topk(2, dim=1).values
    return scale * (top2[:, 0] - top2[:, 1])


class EpsilonSchedule:
    """ε of the policy over options: linear from ``start`` by ``decay`` per episode to ``end`` (Table 4)."""

    def __init__(self, start: float = 1.0, end: float = 0.05, decay: float = 1e-3) -> None:
        self.start, self.end, self.decay = float(start), float(end), float(decay)

    def value(self, episodes_since_learning_start: int) -> float:
        """max(end, start − decay·episodes); the caller passes 0 before option learning starts."""
        return max(self.end, self.start - self.decay * max(0, episodes_since_learning_start))


def epsilon_greedy(q: np.ndarray, epsilon: float, rng: np.random.Generator) -> int:
    """Policy over options (Sec. 4.4): uniform with probability ε, else argmax with random tie-break."""
    q = np.asarray(q)
    if rng.random() < epsilon:
        return int(rng.integers(q.shape[0]))
    best = np.flatnonzero(q == q.max())
    return int(best[0]) if best.size == 1 else int(rng.choice(best))


def applicability_mask_discrete(source_probs: Tensor, actions: Tensor, options: Tensor) -> Tensor:
    """m_i = 1 iff i = o or argmax_a π_i(a|s) = a, [B, n] float (Alg. 2 l. 3).

    Ties between a source's most probable actions go to the first one (torch.argmax).
    """
    greedy = source_probs.argmax(dim=-1)  # [B, n]
    mask = greedy == actions.long()[:, None]
    mask[torch.arange(mask.shape[0]), options.long()] = True
    return mask.float()


def applicability_mask_continuous(
    source_mean: Tensor, source_std: Tensor, actions: Tensor, options: Tensor, k: float = 1.0
) -> Tensor:
    """m_i = 1 iff i = o or |a_d − μ_i,d(s)| ≤ k·σ_i,d(s) in every dimension d, [B, n] float (Alg. 2 l. 3)."""
    inside = ((actions[:, None, :] - source_mean).abs() <= k * source_std).all(dim=-1)
    inside[torch.arange(inside.shape[0]), options.long()] = True
    return inside.float()


def sample_termination(beta: float, rng: np.random.Generator) -> bool:
    """Call-and-return: the active option ends at s′ with probability β(s′,o) (Alg. 1 l. 12)."""
    return bool(rng.random() < beta)
