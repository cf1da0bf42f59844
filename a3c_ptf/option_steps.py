"""The option learner's gradient steps — Alg. 2 and Eq. (5) with Adam — in numpy.

The option network is a 2 × 32 MLP; a torch step on a batch of 32 (forward, autograd, Adam over
eight tensors) is ~0.7 ms of which almost all is per-call overhead, and the central learner
makes one termination step per arriving batch plus its option-value updates. The same step by
hand in numpy costs a fraction of that, leaving the CPU to the workers on a small machine.

The arrays are views of the torch networks' parameters: a step here is seen by
``ParameterStore.publish`` and by ``load_state_dict`` without copies. The reference is the
torch code of :mod:`a3c_ptf.options` with ``torch.optim.Adam``; a test checks that both give the
same parameters step after step. As in torch, a step updates only the tensors its loss reaches
(the value loss: trunk and Q head; the termination loss: trunk and β head), and each tensor keeps
its own Adam step count.
"""
from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from a3c_ptf.networks import OptionNetwork
from a3c_ptf.options import XI_RELATIVE

# Activation and its derivative from (pre-activation z, activation h).
_ACT = {
    "relu": (lambda z: np.maximum(z, 0.0), lambda z, h: (z > 0.0).astype(z.dtype)),
    "relu6": (lambda z: np.clip(z, 0.0, 6.0), lambda z, h: ((z > 0.0) & (z < 6.0)).astype(z.dtype)),
    "tanh": (np.tanh, lambda z, h: 1.0 - h * h),
}


def _views(layer: nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    return layer.weight.detach().numpy(), layer.bias.detach().numpy()


def _flat(arrays: list[np.ndarray]) -> np.ndarray:
    return np.concatenate([a.ravel() for a in arrays])


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-x))


class _Net:
    """Numpy views of an OptionNetwork: forward with the intermediates a backward needs."""

    def __init__(self, net: OptionNetwork):
        self.trunk = [_views(m) for m in net.trunk if isinstance(m, nn.Linear)]
        self.q_head, self.beta_head = _views(net.q_head), _views(net.beta_head)
        self.act, self.act_grad = _ACT[net.activation]
        self.q_tanh = net.q_tanh

    def forward(self, x: np.ndarray, heads=("q", "beta")):
        """(inputs of each trunk layer, pre-activations, last hidden, {head: output})."""
        inputs, zs, h = [], [], x
        for w, b in self.trunk:
            inputs.append(h)
            z = h @ w.T + b
            zs.append(z)
            h = self.act(z)
        out = {}
        if "q" in heads:
            out["q"] = h @ self.q_head[0].T + self.q_head[1]
            if self.q_tanh:
                out["q"] = np.tanh(out["q"])
        if "beta" in heads:
            out["beta"] = _sigmoid(h @ self.beta_head[0].T + self.beta_head[1])
        return inputs, zs, h, out

    def backward(self, inputs, zs, h, head, d_out) -> list[np.ndarray]:
        """Gradients [W_1, b_1, …, W_head, b_head] for d loss / d (head's pre-sigmoid output)."""
        grads = [d_out.T @ h, d_out.sum(0)]
        dh = d_out @ head[0]
        outputs = inputs[1:] + [h]
        for i in reversed(range(len(self.trunk))):
            dz = dh * self.act_grad(zs[i], outputs[i])
            grads[:0] = [dz.T @ inputs[i], dz.sum(0)]
            if i:
                dh = dz @ self.trunk[i][0]
        return grads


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
    """Alg. 2's option-value step and Eq. (5)'s termination step on ``net`` (numpy, Adam).

    ``net``'s parameters are moved into one flat buffer (Q head, trunk, β head, in that order,
    so that each step's tensors are contiguous); the module keeps working as before.
    """

    def __init__(self, net: OptionNetwork, target: OptionNetwork, lr: float,
                 separate_optimizers: bool = False):
        heads = {"q": [net.q_head.weight, net.q_head.bias],
                 "trunk": [p for m in net.trunk if isinstance(m, nn.Linear)
                           for p in (m.weight, m.bias)],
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
        self.net, self.target = _Net(net), _Net(target)
        self.adam = _FlatAdam(flat.numpy(), segments, lr)
        # The authors' two optimizers: the trunk then has one set of moments per loss.
        self.beta_adam = _FlatAdam(flat.numpy(), segments, lr) if separate_optimizers else self.adam

    def value_step(self, obs, rewards, next_obs, terminated, masks, gamma: float,
                   double_max: bool = False) -> float:
        """One Alg. 2 step on a minibatch; returns Σ m (y − Q)² / B before the step."""
        batch = len(rewards)
        inputs, zs, h, out = self.net.forward(np.concatenate([obs, next_obs]))
        q, q_next_online = out["q"][:batch], out["q"][batch:]
        beta_next = out["beta"][batch:]
        q_target_next = self.target.forward(next_obs, heads=("q",))[3]["q"]
        if double_max:  # the authors' variant: Q′(s′, argmax_o′ Q(s′, o′))
            best = q_next_online.argmax(1)
            max_term = q_target_next[np.arange(batch), best][:, None]
        else:
            max_term = q_target_next.max(1, keepdims=True)
        u = (1.0 - beta_next) * q_target_next + beta_next * max_term  # Eq. (3)
        y = rewards[:, None] + gamma * (1.0 - terminated)[:, None] * u
        diff = q - y
        loss = float((masks * diff * diff).sum() / batch)
        d_q = (2.0 / batch) * masks * diff
        if self.net.q_tanh:  # through tanh: d/dz tanh z = 1 − tanh² z
            d_q = d_q * (1.0 - q * q)
        grads = self.net.backward([x[:batch] for x in inputs], [z[:batch] for z in zs],
                                  h[:batch], self.net.q_head, d_q)
        self.adam.step(("q", "trunk"), _flat(grads[-2:] + grads[:-2]))
        return loss

    def termination_step(self, next_obs, options, xi: float | str | None) -> float:
        """One Eq. (5) step on arrived non-terminal transitions; ``xi`` None: the authors' gap rule;
        "relative": ``XI_RELATIVE`` × mean |Q(s′, ·)| per row.

        Returns the surrogate mean(β(s′, o)·(A(s′, o) + ξ)) before the step.
        """
        k = len(options)
        inputs, zs, h, out = self.net.forward(next_obs)
        q, beta = out["q"], out["beta"]
        rows = np.arange(k)
        advantage = q[rows, options] - q.max(1)
        if xi is None:
            top2 = np.sort(q, axis=1)[:, -2:] if q.shape[1] > 1 else None
            xi_rows = 0.8 * (top2[:, 1] - top2[:, 0]) if top2 is not None else np.zeros(k, q.dtype)
        elif xi == "relative":
            xi_rows = XI_RELATIVE * np.abs(q).mean(1)
        else:
            xi_rows = xi
        weight = advantage + xi_rows
        active = beta[rows, options]
        loss = float((active * weight).mean())
        d_logit = np.zeros_like(beta)
        d_logit[rows, options] = weight * active * (1.0 - active) / k
        grads = self.net.backward(inputs, zs, h, self.net.beta_head, d_logit)
        self.beta_adam.step(("trunk", "beta"), _flat(grads))
        return loss
