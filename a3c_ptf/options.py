"""The workers' side of the option module: the ε schedule and the constants of ξ (Eq. (5)); the
call-and-return's draws and ε-greedy choice, and the applicability masks, are compiled, in
``a3c_ptf/rollout_kernel.py``.

The option-value and termination equations themselves are the option learner's, in numpy:
``a3c_ptf/option_steps.py``.
"""
from __future__ import annotations

import numpy as np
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
