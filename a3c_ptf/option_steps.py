"""The option module's equations and the learner's gradient steps with Adam, in numpy.

The option-value target of Eq. (3) and Algorithm 2, the termination step of Eq. (5) with its
ξ rules: the one form of them that runs (the option learner calls nothing else). The tests hold
them to hand-computed numbers and to a torch oracle with autograd (``tests/oracles.py``).

The option network is a 2 × 32 MLP; a torch step on a batch of 32 (forward, autograd, Adam over
eight tensors) is ~0.7 ms of which almost all is per-call overhead, and the central learner
makes one termination step per arriving batch plus its option-value updates. The same step by
hand in numpy costs a fraction of that, leaving the CPU to the workers on a small machine.

The arrays are views of the torch networks' parameters: a step here is seen by
``ParameterStore.publish`` and by ``load_state_dict`` without copies. A test checks that the
steps give the parameters that the oracle with ``torch.optim.Adam`` gives, step after step. As in
torch, a step updates only the tensors its loss reaches (the value loss: trunk and Q head; the
termination loss: trunk and β head), and each tensor keeps its own Adam step count.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from a3c_ptf.networks import OptionNetwork, linears
from a3c_ptf.options import XI_ADAPTIVE, XI_RELATIVE


def option_value_upon_arrival(q_target_next: np.ndarray, beta_next: np.ndarray,
                              q_online_next: np.ndarray | None = None,
                              double_max: bool = False) -> np.ndarray:
    """Eq. (3): U(s′,o) = (1 − β(s′,o))·Q′(s′,o) + β(s′,o)·max_o′ Q′(s′,o′), [B, n].

    With ``double_max`` the max term is Q′(s′, argmax_o′ Q(s′,o′)) with the online Q (the
    authors' double-DQN variant).
    """
    if double_max:
        if q_online_next is None:
            raise ValueError("double_max=True needs q_online_next (the online network's Q(s′,·))")
        best = q_online_next.argmax(1)
        max_term = q_target_next[np.arange(len(best)), best][:, None]
    else:
        max_term = q_target_next.max(1, keepdims=True)
    return (1.0 - beta_next) * q_target_next + beta_next * max_term


def option_value_target(rewards: np.ndarray, terminated: np.ndarray, upon_arrival: np.ndarray,
                        gamma: float) -> np.ndarray:
    """Alg. 2 l. 5: y = r + γ(1 − terminated)·U(s′, ·), one target per option, [B, n]."""
    return rewards[:, None] + gamma * (1.0 - terminated)[:, None] * upon_arrival


def option_value_loss(q: np.ndarray, y: np.ndarray, masks: np.ndarray) -> tuple[float, np.ndarray]:
    """Alg. 2 l. 6: Σ_b Σ_o m_{b,o}(y_{b,o} − Q_{b,o})² / B, and its gradient with respect to Q."""
    batch = len(q)
    diff = q - y
    return float((masks * diff * diff).sum() / batch), (2.0 / batch) * masks * diff


def option_advantage(q_next: np.ndarray, options: np.ndarray) -> np.ndarray:
    """A(s′,o) = Q(s′,o) − max_o′ Q(s′,o′) per row [B], as after Eq. (4); 0 for the best option."""
    return q_next[np.arange(len(options)), options] - q_next.max(1)


def adaptive_xi(q_next: np.ndarray, scale: float = XI_ADAPTIVE) -> np.ndarray:
    """The authors' ξ of Eq. (5): scale × (largest − second-largest option value) per row [B]."""
    if q_next.shape[1] < 2:
        return np.zeros(len(q_next), q_next.dtype)
    top2 = np.sort(q_next, axis=1)[:, -2:]
    return scale * (top2[:, 1] - top2[:, 0])


def relative_xi(q_next: np.ndarray, fraction: float = XI_RELATIVE) -> np.ndarray:
    """``--xi relative``, ξ of Eq. (5) per row [B]: ``fraction`` × mean_o |Q(s′, o)|."""
    return fraction * np.abs(q_next).mean(1)


def termination_xi(q_next: np.ndarray, xi: float | str | None) -> float | np.ndarray:
    """ξ of Eq. (5): ``xi`` itself, :func:`adaptive_xi` for None, :func:`relative_xi` for "relative"."""
    if xi is None:
        return adaptive_xi(q_next)
    if xi == "relative":
        return relative_xi(q_next)
    return xi


def termination_loss(beta_active: np.ndarray, weight: np.ndarray) -> tuple[float, np.ndarray]:
    """Eq. (5) as a descent step: the surrogate mean(β(s′,o)·(A + ξ)) over the batch and its
    gradient with respect to β's logit, (A + ξ)·β(1 − β)/B; ``weight`` is A + ξ per row.

    θ_β ← θ_β − α ∂loss/∂θ_β lowers β for the best option (A = 0, ξ > 0) and raises it for one
    worse by more than ξ.
    """
    loss = float((beta_active * weight).mean())
    return loss, weight * beta_active * (1.0 - beta_active) / len(weight)


def _flat(arrays: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([a.ravel() for a in arrays])


class _FlatAdam:
    """torch.optim.Adam (no weight decay, no amsgrad) on one flat numpy parameter vector.

    The vector is split into segments, each with its own step count, as torch keeps one per
    tensor; a step updates one contiguous run of segments. One pass over the moments instead
    of one per tensor: small arrays cost numpy a call each, whatever their size.
    """

    def __init__(self, flat: np.ndarray, segments: dict[str, tuple[int, int]], lr: float,
                 betas=(0.9, 0.999), eps=1e-8):
        self.flat, self.segments = flat, segments
        self.lr, (self.beta1, self.beta2), self.eps = lr, betas, eps
        self.m, self.v = np.zeros_like(flat), np.zeros_like(flat)
        self.t = dict.fromkeys(segments, 0)

    def step(self, names: tuple[str, ...], grad: np.ndarray) -> None:
        """Adam on the segments ``names`` (contiguous, in order) with their flat gradient."""
        lo, hi = self.segments[names[0]][0], self.segments[names[-1]][1]
        b1, b2 = self.beta1, self.beta2
        m, v = self.m[lo:hi], self.v[lo:hi]
        m += (grad - m) * (1.0 - b1)  # torch's lerp
        v *= b2
        v += (1.0 - b2) * grad * grad
        for name in names:
            self.t[name] += 1
            t = self.t[name]
            a, b = self.segments[name]
            denom = np.sqrt(self.v[a:b]) / math.sqrt(1.0 - b2 ** t) + self.eps
            self.flat[a:b] -= (self.lr / (1.0 - b1 ** t)) * self.m[a:b] / denom


class OptionSteps:
    """Algorithm 2's option-value step and Eq. (5)'s termination step on ``net`` (numpy, Adam).

    ``net``'s parameters are moved into one flat buffer (Q head, trunk, β head, in that order,
    so that each step's tensors are contiguous); the module keeps working as before.
    """

    def __init__(self, net: OptionNetwork, target: OptionNetwork, lr: float,
                 separate_optimizers: bool = False):
        heads = {"q": [net.q_head.weight, net.q_head.bias],
                 "trunk": [p for m in linears(net.trunk) for p in (m.weight, m.bias)],
                 "beta": [net.beta_head.weight, net.beta_head.bias]}
        flat = torch.zeros(sum(p.numel() for ps in heads.values() for p in ps))
        segments, at = {}, 0
        with torch.no_grad():
            for name, params in heads.items():
                start = at
                for p in params:
                    view = flat[at:at + p.numel()].view_as(p)
                    view.copy_(p)
                    p.data = view
                    at += p.numel()
                segments[name] = (start, at)
        self.net, self.target = net.numpy_view(), target.numpy_view()
        self.q_tanh = net.q_tanh
        self.adam = _FlatAdam(flat.numpy(), segments, lr)
        # The authors' two optimizers: the trunk then has one set of moments per loss.
        self.beta_adam = _FlatAdam(flat.numpy(), segments, lr) if separate_optimizers else self.adam

    def value_step(self, obs, rewards, next_obs, terminated, masks, gamma: float,
                   double_max: bool = False) -> float:
        """One Alg. 2 step on a minibatch; returns Σ m (y − Q)² / B before the step."""
        batch = len(rewards)
        inputs, zs, h = self.net.trace(np.concatenate([obs, next_obs]))
        out = self.net.outputs(h)
        q, q_next_online = out["q"][:batch], out["q"][batch:]
        beta_next = out["beta"][batch:]
        q_target_next = self.target(next_obs, heads=("q",))["q"]
        u = option_value_upon_arrival(q_target_next, beta_next, q_next_online, double_max)
        loss, d_q = option_value_loss(q, option_value_target(rewards, terminated, u, gamma), masks)
        if self.q_tanh:  # through tanh: d/dz tanh z = 1 − tanh² z
            d_q = d_q * (1.0 - q * q)
        grads = self.net.backward([x[:batch] for x in inputs], [z[:batch] for z in zs],
                                  h[:batch], "q", d_q)
        self.adam.step(("q", "trunk"), _flat(grads[-2:] + grads[:-2]))
        return loss

    def termination_step(self, next_obs, options, xi: float | str | None) -> float:
        """One Eq. (5) step on arrived non-terminal transitions, ξ as :func:`termination_xi`.

        Returns the surrogate mean(β(s′, o)·(A(s′, o) + ξ)) before the step.
        """
        inputs, zs, h = self.net.trace(next_obs)
        out = self.net.outputs(h)
        q, beta = out["q"], out["beta"]
        rows = np.arange(len(options))
        weight = option_advantage(q, options) + termination_xi(q, xi)
        loss, d_active = termination_loss(beta[rows, options], weight)
        d_logit = np.zeros_like(beta)
        d_logit[rows, options] = d_active
        grads = self.net.backward(inputs, zs, h, "beta", d_logit)
        self.beta_adam.step(("trunk", "beta"), _flat(grads))
        return loss
