"""Algorithm 2's option-value step and Eq. (5)'s termination step, each as one compiled (numba)
function: the option learner's hot loop.

``OptionSteps.value_step`` (a3c_ptf/option_steps.py) makes an update in ~45 numpy calls; at the
paper's 2 × 32 option network each call costs more than its arithmetic. The same step as one
numba function (Eq. (3) of the paper, Alg. 2 l. 5–6, the backward, torch's Adam) costs about
0.75× (grid) and 0.45× (pinball) of the numpy step's time (docs/BENCHMARKS.md). The termination
step, one per arriving rollout batch, was the learner's largest cost per batch where option
updates are rationed (``--option-update-ratio``); compiled, it costs about half as much.

It covers the paper's option network: two relu layers, a linear Q head (no tanh) and the plain
max of Eq. (3) (no double max); ``CompiledValueStep.supports`` says why not for any other, and
the learner then keeps the numpy step. It reads and writes the learner's own arrays (the flat
parameters, the gradient row, Adam's moments and step counts), so the termination step, the
target copies, publication and checkpoints see its updates as they see the numpy step's.
``tests/test_option_kernel.py`` holds both to the numpy steps over many steps.

Importing this module imports numba. The first call compiles (~8 s on the dev machine, more
under load); ``cache=True`` keeps the machine code in ``__pycache__`` beside this file, from
which a later process loads it in well under a second.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from a3c_ptf.networks import ACTIVATIONS
from a3c_ptf.options import XI_ADAPTIVE, XI_RELATIVE, XI_SPREAD


@njit(cache=True, error_model="numpy")
def _relu_into(z, h):
    """h[:, :-1] = relu(z); h's last column (the ones of the bias row) untouched."""
    for i in range(z.shape[0]):
        for j in range(z.shape[1]):
            h[i, j] = z[i, j] if z[i, j] > 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def _relu_back(d, z):
    """d ← d·relu′(z), in place."""
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            if z[i, j] <= 0.0:
                d[i, j] = 0.0


@njit(cache=True, error_model="numpy")
def _adam(flat, grad, moments, lo, hi, t, lr, beta1, beta2, eps):
    """torch's Adam on flat[lo:hi] at step count t, regrouped as _FlatAdam.step regroups it."""
    root = np.sqrt(1.0 - beta2 ** t)
    step = np.float32(lr * root / (1.0 - beta1 ** t))
    floor = np.float32(eps * root)
    gain1, gain2 = np.float32(1.0 - beta1), np.float32(1.0 - beta2)
    b1, b2 = np.float32(beta1), np.float32(beta2)
    first, second = moments[0], moments[1]
    for k in range(lo, hi):
        g = grad[k]
        m = b1 * first[k] + gain1 * g
        v = b2 * second[k] + gain2 * (g * g)
        first[k] = m
        second[k] = v
        flat[k] -= m / (np.sqrt(v) + floor) * step


@njit(cache=True, error_model="numpy", inline="always")  # as if written out in the step
def _blocks(flat, ends, n_in, w1, w2):
    """The flat vector's ``[in + 1, out]`` blocks, as OptionSteps lays them out: Q head, layer 1,
    layer 2, β head."""
    n = (ends[1] - ends[0]) // (w2 + 1)
    return (flat[ends[0]:ends[1]].reshape((w2 + 1, n)),
            flat[ends[1]:ends[2]].reshape((n_in + 1, w1)),
            flat[ends[2]:ends[3]].reshape((w1 + 1, w2)),
            flat[ends[3]:ends[4]].reshape((w2 + 1, n)))


@njit(cache=True, error_model="numpy", inline="always")  # as if written out in the step
def _trunk(x, w_1, w_2, h1, h2):
    """The two relu layers on rows x (with their ones column): the pre-activations (z1, z2), the
    activations into h1 and h2."""
    z1 = np.dot(x, w_1)
    _relu_into(z1, h1)
    z2 = np.dot(h1, w_2)
    _relu_into(z2, h2)
    return z1, z2


@njit(cache=True, error_model="numpy", inline="always")  # as if written out in the step
def _trunk_backward(d_head, w_head, w_2, x, h1, z1, z2, grad, ends):
    """From d loss / d (a head's linear output) ``d_head`` on rows x: layer 2's and layer 1's
    gradients into their parts of ``grad`` (h1, z1, z2: the forward's, on the same rows)."""
    d2 = np.dot(d_head, w_head[:-1].T)
    _relu_back(d2, z2)
    grad[ends[2]:ends[3]] = np.dot(h1.T, d2).ravel()
    d1 = np.dot(d2, w_2[:-1].T)
    _relu_back(d1, z1)
    grad[ends[1]:ends[2]] = np.dot(x.T, d1).ravel()


@njit(cache=True, error_model="numpy")
def value_step(flat, target, ends, x, tx, h1, h2, th1, th2, obs, next_obs, rewards, terminated,
               masks, gamma, grad, moments, t_q, t_trunk, lr, beta1, beta2, eps):
    """One Alg. 2 step on the flat parameters (OptionSteps' layout: Q head, layer 1, layer 2,
    β head, each ``[in + 1, out]``); returns Σ m (y − Q)² / B before the step."""
    b = obs.shape[0]
    n_in, w1, w2 = x.shape[1] - 1, h1.shape[1] - 1, h2.shape[1] - 1
    w_q, w_1, w_2, w_b = _blocks(flat, ends, n_in, w1, w2)
    t_q_head, t_1, t_2, _ = _blocks(target, ends, n_in, w1, w2)
    n = w_q.shape[1]
    x[:b, :-1] = obs
    x[b:, :-1] = next_obs
    tx[:, :-1] = next_obs
    # The online network on s and s′ at once, the target network on s′ (Eq. (3)'s Q′).
    z1, z2 = _trunk(x, w_1, w_2, h1, h2)
    q = np.dot(h2, w_q)
    logit_next = np.dot(h2[b:], w_b)
    _trunk(tx, t_1, t_2, th1, th2)
    q_target = np.dot(th2, t_q_head)
    d_q = np.empty((b, n), np.float32)
    loss = 0.0
    one, two_over_b = np.float32(1.0), np.float32(2.0 / b)
    for i in range(b):
        best = q_target[i, 0]
        for o in range(1, n):
            best = max(best, q_target[i, o])
        discount = np.float32(gamma) * (one - terminated[i])
        for o in range(n):
            beta = one / (one + np.exp(-logit_next[i, o]))
            # Eq. (3) and Alg. 2 l. 5: y = r + γ(1 − terminated)·(Q′ + β·(max Q′ − Q′)).
            y = rewards[i] + discount * (q_target[i, o] + beta * (best - q_target[i, o]))
            diff = q[i, o] - y
            g = masks[i, o] * diff
            loss += g * diff
            d_q[i, o] = g * two_over_b
    grad[ends[0]:ends[1]] = np.dot(h2[:b].T, d_q).ravel()
    _trunk_backward(d_q, w_q, w_2, x[:b], h1[:b], z1[:b], z2[:b], grad, ends)
    # Adam on the Q head and on the trunk, each with its own step count, as torch keeps them.
    _adam(flat, grad, moments, ends[0], ends[1], t_q, lr, beta1, beta2, eps)
    _adam(flat, grad, moments, ends[1], ends[3], t_trunk, lr, beta1, beta2, eps)
    return loss / b


#: ξ of Eq. (5) as :func:`termination_step` takes it: a number, or one of the per-row rules of
#: a3c_ptf/option_steps.py ``termination_xi`` (None there is the adaptive rule).
XI_CODES = {"number": 0, None: 1, "relative": 2, "spread": 3}


@njit(cache=True, error_model="numpy")
def termination_step(flat, ends, x, h1, h2, next_obs, options, xi_code, xi, xi_scale, grad,
                     moments, t_trunk, t_beta, lr, beta1, beta2, eps):
    """One Eq. (5) step (OptionSteps.termination_step) on the flat parameters, as
    :func:`value_step` lays them out: the surrogate mean_i β(s′_i, o_i)·(A(s′_i, o_i) + ξ_i)
    and its gradient through the β head and the trunk, then Adam on both; returns the
    surrogate before the step. ξ_i (``xi_code``, :data:`XI_CODES`): ``xi``, or ``xi_scale`` ×
    (largest − second-largest Q(s′_i, ·)), × mean_o |Q(s′_i, o)|, × (largest − smallest)."""
    b = next_obs.shape[0]
    n_in, w1, w2 = x.shape[1] - 1, h1.shape[1] - 1, h2.shape[1] - 1
    w_q, w_1, w_2, w_b = _blocks(flat, ends, n_in, w1, w2)
    n = w_q.shape[1]
    x = x[:b]
    h1, h2 = h1[:b], h2[:b]
    x[:, :-1] = next_obs
    z1, z2 = _trunk(x, w_1, w_2, h1, h2)
    q = np.dot(h2, w_q)
    logit = np.dot(h2, w_b)
    d_logit = np.zeros((b, n), np.float32)
    loss = np.float32(0.0)
    one, inv_b = np.float32(1.0), np.float32(1.0 / b)
    for i in range(b):
        o = options[i]
        top, second, bottom, size = q[i, 0], np.float32(-np.inf), q[i, 0], abs(q[i, 0])
        for k in range(1, n):
            v = q[i, k]
            if v > top:
                top, second = v, top
            elif v > second:
                second = v
            bottom = min(bottom, v)
            size += abs(v)
        if xi_code == 0:
            xi_i = np.float32(xi)
        elif xi_code == 1:
            xi_i = np.float32(xi_scale) * (top - second) if n > 1 else np.float32(0.0)
        elif xi_code == 2:
            xi_i = np.float32(xi_scale) * (size / np.float32(n))
        else:
            xi_i = np.float32(xi_scale) * (top - bottom)
        weight = (q[i, o] - top) + xi_i  # A(s′, o) + ξ
        beta = one / (one + np.exp(-logit[i, o]))
        loss += beta * weight
        d_logit[i, o] = weight * beta * (one - beta) * inv_b
    grad[ends[3]:ends[4]] = np.dot(h2.T, d_logit).ravel()
    _trunk_backward(d_logit, w_b, w_2, x, h1, z1, z2, grad, ends)
    # Adam on the trunk and on the β head, each with its own step count, as torch keeps them.
    _adam(flat, grad, moments, ends[1], ends[3], t_trunk, lr, beta1, beta2, eps)
    _adam(flat, grad, moments, ends[3], ends[4], t_beta, lr, beta1, beta2, eps)
    return loss / b


class CompiledValueStep:
    """``OptionSteps.value_step`` for the paper's option network, by :func:`value_step`, on the
    ``OptionSteps``' own parameters and Adam state."""

    def __init__(self, steps):
        why = self.supports(steps)
        if why:
            raise ValueError(why)
        net, adam = steps.net, steps.adam
        blocks = [net.q_head, *net.layers, net.beta_head]
        self.ends = np.cumsum([0] + [blk.size for blk in blocks]).astype(np.int64)
        self.adam, self.flat, self.target = adam, adam.flat, steps.target_flat
        self.grad, self.moments = adam.grads[0], adam.moments
        self.beta_adam = steps.beta_adam  # the termination step's (the authors' preset: its own)
        self.hyper = (float(adam.lr), float(adam.beta1), float(adam.beta2), float(adam.eps))
        self.in_dim, self.widths = net.in_dim, net.widths
        self._buffers: dict[int, tuple] = {}
        self._term_buffers: tuple | None = None

    @staticmethod
    def supports(steps) -> str:
        """Why the compiled step cannot stand in for ``steps.value_step`` ('' if it can)."""
        net = steps.net
        if len(net.layers) != 2 or net.act is not ACTIVATIONS["relu"].numpy or steps.q_tanh:
            return ("the compiled option-value step covers the paper's option network only "
                    "(two relu layers, a linear Q head)")
        return ""

    def buffers(self, batch: int) -> tuple:
        """Each layer's input with its ones column, for the online (2·B rows) and target (B)."""
        got = self._buffers.get(batch)
        if got is None:
            def ones(rows, width):
                return np.ones((rows, width + 1), np.float32)
            (w1, w2), d = self.widths, self.in_dim
            got = self._buffers[batch] = (ones(2 * batch, d), ones(batch, d), ones(2 * batch, w1),
                                          ones(2 * batch, w2), ones(batch, w1), ones(batch, w2))
        return got

    def __call__(self, obs, rewards, next_obs, terminated, masks, gamma: float,
                 double_max: bool = False) -> float:
        if double_max:
            raise ValueError("the compiled option-value step has no double max (Eq. (3) with "
                             "the online argmax); use the numpy step")
        t = self.adam.t
        t["q"] += 1
        t["trunk"] += 1
        return value_step(self.flat, self.target, self.ends, *self.buffers(len(rewards)), obs,
                          next_obs, rewards, terminated, masks, float(gamma), self.grad,
                          self.moments, t["q"], t["trunk"], *self.hyper)

    def termination(self, next_obs, options, xi: float | str | None) -> float:
        """``OptionSteps.termination_step`` (Eq. (5)) by :func:`termination_step`."""
        rows = len(options)
        x, h1, h2 = self._termination_buffers(rows)
        code = XI_CODES["number" if not (xi is None or isinstance(xi, str)) else xi]
        scale = {1: XI_ADAPTIVE, 2: XI_RELATIVE, 3: XI_SPREAD}.get(code, 0.0)
        t = self.beta_adam.t
        t["trunk"] += 1
        t["beta"] += 1
        return float(termination_step(
            self.flat, self.ends, x, h1, h2, np.ascontiguousarray(next_obs, np.float32),
            np.ascontiguousarray(options, np.int64), code, 0.0 if code else float(xi), scale,
            self.grad, self.beta_adam.moments, t["trunk"], t["beta"], *self.hyper))

    def _termination_buffers(self, rows: int) -> tuple:
        """Each layer's input with its ones column, for at least ``rows`` rows (the step uses
        the first ``rows``)."""
        got = self._term_buffers
        if got is None or len(got[0]) < rows:
            (w1, w2), d = self.widths, self.in_dim
            got = self._term_buffers = tuple(np.ones((max(rows, 64), w + 1), np.float32)
                                             for w in (d, w1, w2))
        return got

    def warm_up(self, batch: int, n_options: int) -> None:
        """Compile (or load from numba's cache) on throwaway copies: nothing of the learner's
        own state changes."""
        d = self.in_dim
        zeros = np.zeros
        value_step(self.flat.copy(), self.target.copy(), self.ends, *(
            b.copy() for b in self.buffers(batch)), zeros((batch, d), np.float32),
            zeros((batch, d), np.float32), zeros(batch, np.float32), zeros(batch, np.float32),
            zeros((batch, n_options), np.float32), 0.99, self.grad.copy(), self.moments.copy(),
            1, 1, *self.hyper)
        termination_step(self.flat.copy(), self.ends, *(b.copy() for b in
                                                        self._termination_buffers(3)),
                         zeros((3, d), np.float32), zeros(3, np.int64), 1, 0.0, 0.1,
                         self.grad.copy(), self.moments.copy(), 1, 1, *self.hyper)
