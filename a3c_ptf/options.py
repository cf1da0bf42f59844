"""The workers' side of the option module: the ε schedule, the applicability masks, and the
constants of ξ (Eq. (5)); the call-and-return's draws and ε-greedy choice are compiled, in
``a3c_ptf/rollout_kernel.py``.

The option-value and termination equations themselves are the option learner's, in numpy:
``a3c_ptf/option_steps.py``.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

#: ξ of Eq. (5) with ``--xi adaptive``: this fraction of the gap between the two largest option
#: values (the authors' code).
XI_ADAPTIVE = 0.8

#: ``--xi relative``: ξ is this fraction of the mean |option value| at s′ (the paper's 0.001 for
#: values of about 1), so that it stays below the option-value gaps at any reward scale.
XI_RELATIVE = 0.001
#: ``--xi spread``: ξ as this share of the spread (largest − smallest) of Q(s′, ·).
XI_SPREAD = 0.5


class EpsilonSchedule:
    """ε of the policy over options: linear from ``start`` by ``decay`` per episode to ``end`` (Table 4)."""

    def __init__(self, start: float = 1.0, end: float = 0.05, decay: float = 1e-3) -> None:
        self.start, self.end, self.decay = float(start), float(end), float(decay)

    def value(self, episodes_since_learning_start: int) -> float:
        """max(end, start − decay·episodes); the caller passes 0 before option learning starts."""
        return max(self.end, self.start - self.decay * max(0, episodes_since_learning_start))


def as_numpy(x) -> np.ndarray:
    """A tensor's (detached) or an array-like's numpy view: the rollout's few numbers are
    cheaper in numpy than in torch."""
    return x.detach().numpy() if isinstance(x, Tensor) else np.asarray(x)


def applicability_mask_discrete(source_probs: Tensor, actions: Tensor, options: Tensor,
                                active: bool = True) -> Tensor:
    """m_i = 1 iff i = o (unless ``active`` is False) or argmax_a π_i(a|s) = a, [B, n] float
    (Alg. 2 l. 3).

    Ties between a source's most probable actions go to the first one (as torch.argmax and
    numpy's argmax both do). In numpy on the tensors' memory: a rollout's mask is a handful of
    tiny operations, each ~5× dearer in torch.
    """
    mask = as_numpy(source_probs).argmax(-1) == as_numpy(actions).astype(np.int64)[:, None]
    if active:
        _mark_active(mask, options)
    return torch.from_numpy(mask.astype(np.float32))


def _mark_active(mask: np.ndarray, options) -> None:
    """m_o = 1 for the active option o, on the steps where o is one of the mask's sources (not
    ``--self-option``'s extra option, which has no column here)."""
    options = as_numpy(options).astype(np.int64)
    rows = np.flatnonzero(options < mask.shape[1])
    mask[rows, options[rows]] = True


def applicability_mask_continuous(
    source_mean: Tensor, source_std: Tensor, actions: Tensor, options: Tensor, k: float = 1.0,
    active: bool = True,
) -> Tensor:
    """m_i = 1 iff i = o (unless ``active`` is False) or |a_d − μ_i,d(s)| ≤ k·σ_i,d(s) in every
    dimension d, [B, n] float (Alg. 2 l. 3)."""
    inside = (np.abs(as_numpy(actions)[:, None, :] - as_numpy(source_mean))
              <= k * as_numpy(source_std)).all(-1)
    if active:
        _mark_active(inside, options)
    return torch.from_numpy(inside.astype(np.float32))
