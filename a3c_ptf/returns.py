"""Return targets: n-step returns (A3C) and GAE (PPO); termination vs truncation is decided here, once."""
from __future__ import annotations

import torch
from torch import Tensor


def _floats(x: Tensor) -> list[float]:
    return x.detach().reshape(-1).tolist()


def n_step_returns(rewards: Tensor, bootstrap_value: float | Tensor, gamma: float) -> Tensor:
    """R_t = r_t + γ R_{t+1}, R_T = bootstrap (Alg. 1 l. 14–16).

    The caller passes 0 when the rollout ended by termination and V(s_T) otherwise (truncation
    included). The result is a constant target (no gradient).
    """
    # Plain Python floats: a T = 32 loop of tensor ops would cost ~100 µs per rollout.
    running = float(bootstrap_value.detach()) if isinstance(bootstrap_value, Tensor) else float(bootstrap_value)
    out = [0.0] * rewards.numel()
    for t, r in zip(range(rewards.numel() - 1, -1, -1), reversed(_floats(rewards))):
        running = r + gamma * running
        out[t] = running
    return torch.tensor(out, dtype=rewards.dtype if rewards.is_floating_point() else torch.float32)


def gae(
    rewards: Tensor,
    values: Tensor,
    next_values: Tensor,
    terminated: Tensor,
    episode_ends: Tensor,
    gamma: float,
    lam: float,
) -> tuple[Tensor, Tensor]:
    """Generalised advantage estimation (Schulman et al. 2016; for PPO): (advantages, returns).

    delta_t = r_t + γ(1 − term_t)·V(s_{t+1}) − V(s_t); A_t = delta_t + γλ(1 − end_t)·A_{t+1};
    returns = A + V. ``next_values[t]`` is V of the real next observation (also for a truncated
    step, so truncation bootstraps); ``terminated`` cuts the bootstrap, ``episode_ends``
    (terminated or truncated) cuts the λ-trace. Inputs are treated as constants.
    """
    r, v, nv = _floats(rewards), _floats(values), _floats(next_values)
    term, end = _floats(terminated.float()), _floats(episode_ends.float())
    T = len(r)
    adv = [0.0] * T
    running = 0.0
    for t in range(T - 1, -1, -1):
        delta = r[t] + gamma * (1.0 - term[t]) * nv[t] - v[t]
        running = delta + gamma * lam * (1.0 - end[t]) * running
        adv[t] = running
    dtype = values.dtype if values.is_floating_point() else torch.float32
    advantages = torch.tensor(adv, dtype=dtype)
    return advantages, advantages + values.detach().reshape(-1).to(dtype)
