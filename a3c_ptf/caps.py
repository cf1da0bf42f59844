"""Deep-CAPS (Li et al. 2018, as the PTF paper compares it; Sec. 5): options, their actions, masks.

The options are the n source policies followed by the primitive policies (one fixed action
each). Unlike PTF, the agent **executes** the active option: a discrete source its most probable
action, a continuous source a sample of its Gaussian, a primitive its fixed action. Option values
and terminations are learned by the central option learner exactly as in PTF (Eq. (3), Alg. 2,
Eq. (5)), with the applicability mask widened to the primitives. Pure functions, no processes.
"""
from __future__ import annotations

import gymnasium
import numpy as np
import torch
from torch import Tensor


def primitive_actions(action_space) -> list:
    """The primitive policies' fixed actions (the paper's Sec. 5.1 and 5.2).

    Discrete(n): one per action, ``[0, …, n−1]`` (grid: the 4 moves). Box(d,): ``+e_1 … +e_d``,
    ``−e_1 … −e_d`` and the null action 0, each clipped into the box — for Box(2,) exactly the
    paper's pinball primitives (+1,0), (0,+1), (−1,0), (0,−1), (0,0). For d ≠ 2 this is our
    generalisation ("a unit push along one axis, or nothing"; the paper defines none).
    """
    if isinstance(action_space, gymnasium.spaces.Discrete):
        return list(range(int(action_space.n)))
    if isinstance(action_space, gymnasium.spaces.Box) and len(action_space.shape) == 1:
        d = int(action_space.shape[0])
        eye = np.eye(d, dtype=np.float32)
        units = [eye[i] for i in range(d)] + [-eye[i] for i in range(d)] + [np.zeros(d, np.float32)]
        low = np.asarray(action_space.low, np.float32)
        high = np.asarray(action_space.high, np.float32)
        return [np.clip(u, low, high).astype(np.float32) for u in units]
    raise ValueError(f"action_space={action_space!r} is unsupported; allowed: Discrete or 1-D Box")


def option_action(option: int, obs: np.ndarray, sources, primitives: list,
                  generator: torch.Generator | None = None, action_space=None):
    """The action the active option executes at ``obs`` (Deep-CAPS executes its options).

    Options ``0 … n−1`` are the sources (discrete: greedy; continuous: a Gaussian sample, clipped
    into ``action_space`` when given — the executed action is what the masks are tested on);
    options ``n …`` are the primitives.
    """
    n = len(sources)
    if option >= n:
        prim = primitives[option - n]
        return int(prim) if isinstance(prim, (int, np.integer)) else np.array(prim, np.float32)
    source = sources[option]
    if source.discrete:
        return int(source.greedy(obs))
    action = np.asarray(source.act(obs, generator), np.float32)
    if action_space is not None:
        action = np.clip(action, action_space.low, action_space.high).astype(np.float32)
    return action


def caps_applicability_mask(source_params: tuple[Tensor, ...] | None, primitives: list,
                            actions: Tensor, options: Tensor, k: float = 1.0) -> Tensor:
    """The mask m, [B, n_sources + n_primitives] float: m_i = 1 iff i = o or option i selects a.

    A discrete source selects ``a`` iff it is its most probable action (ties: the first); a
    continuous one iff ``|a_d − μ_d| ≤ k·σ_d`` in every dimension; a primitive iff its fixed
    action equals ``a`` exactly. ``source_params`` is ``(probs[B,n,A],)`` or ``(μ, σ)[B,n,D]``
    (``None`` when there are no sources); ``actions`` are the executed actions.
    """
    batch = actions.shape[0]
    parts = []
    if source_params is not None:
        if len(source_params) == 1:
            parts.append(source_params[0].argmax(dim=-1) == actions.long()[:, None])
        else:
            mean, std = source_params
            parts.append(((actions[:, None, :] - mean).abs() <= k * std).all(dim=-1))
    if primitives:
        if actions.dim() == 1:  # discrete
            prim = torch.as_tensor([int(p) for p in primitives])
            parts.append(actions.long()[:, None] == prim[None, :])
        else:
            prim = torch.as_tensor(np.stack(primitives), dtype=actions.dtype)
            parts.append((actions[:, None, :] == prim[None, :, :]).all(dim=-1))
    mask = torch.cat(parts, dim=1) if parts else torch.zeros(batch, 0, dtype=torch.bool)
    mask[torch.arange(batch), options.long()] = True
    return mask.float()
