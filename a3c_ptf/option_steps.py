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
from torch import nn

from a3c_ptf.networks import ACTIVATIONS, ONE, OptionNetwork, linears
from a3c_ptf.options import XI_ADAPTIVE, XI_RELATIVE, XI_SPREAD


def option_value_upon_arrival(q_target_next: np.ndarray, beta_next: np.ndarray,
                              q_online_next: np.ndarray | None = None,
                              double_max: bool = False, out: np.ndarray | None = None) -> np.ndarray:
    """Eq. (3): U(s′,o) = (1 − β(s′,o))·Q′(s′,o) + β(s′,o)·max_o′ Q′(s′,o′), [B, n] (into ``out``).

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
    # Q′ + β·(max − Q′), the same sum regrouped: three in-place calls and no temporary.
    out = np.subtract(max_term, q_target_next, out=out)
    out *= beta_next
    out += q_target_next
    return out


def option_value_target(rewards: np.ndarray, terminated: np.ndarray, upon_arrival: np.ndarray,
                        gamma: float, out: np.ndarray | None = None,
                        discount: np.ndarray | None = None) -> np.ndarray:
    """Alg. 2 l. 5: y = r + γ(1 − terminated)·U(s′, ·), one target per option, [B, n] (into
    ``out``, which may be ``upon_arrival``; ``discount``: a [B] scratch buffer)."""
    discount = np.subtract(ONE, terminated, out=discount)  # 0-d constants, not Python floats
    discount *= np.float32(gamma)
    out = np.multiply(discount[:, None], upon_arrival, out=out)
    out += rewards[:, None]
    return out


def option_value_loss(q: np.ndarray, y: np.ndarray, masks: np.ndarray,
                      out: np.ndarray | None = None,
                      diff: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Alg. 2 l. 6: Σ_b Σ_o m_{b,o}(y_{b,o} − Q_{b,o})² / B, and its gradient with respect to Q
    (into ``out``, which may be ``y``; ``diff``: a scratch buffer shaped as ``q``)."""
    batch = len(q)
    diff = np.subtract(q, y, out=diff)
    d_q = np.multiply(masks, diff, out=out)
    loss = float(np.vdot(d_q, diff)) / batch
    d_q *= np.float32(2.0 / batch)
    return loss, d_q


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


def spread_xi(q_next: np.ndarray, share: float = XI_SPREAD) -> np.ndarray:
    """``--xi spread``, ξ of Eq. (5) per row [B]: ``share`` × (largest − smallest Q(s′, o)), so
    that an option in the upper part of the range keeps running, whatever the values' scale."""
    return share * (q_next.max(1) - q_next.min(1))


def termination_xi(q_next: np.ndarray, xi: float | str | None) -> float | np.ndarray:
    """ξ of Eq. (5): ``xi`` itself, :func:`adaptive_xi` for None, :func:`relative_xi` for
    "relative", :func:`spread_xi` for "spread"."""
    if xi is None:
        return adaptive_xi(q_next)
    if xi == "relative":
        return relative_xi(q_next)
    if xi == "spread":
        return spread_xi(q_next)
    return xi


def termination_loss(beta_active: np.ndarray, weight: np.ndarray) -> tuple[float, np.ndarray]:
    """Eq. (5) as a descent step: the surrogate mean(β(s′,o)·(A + ξ)) over the batch and its
    gradient with respect to β's logit, (A + ξ)·β(1 − β)/B; ``weight`` is A + ξ per row.

    θ_β ← θ_β − α ∂loss/∂θ_β lowers β for the best option (A = 0, ξ > 0) and raises it for one
    worse by more than ξ.
    """
    loss = float((beta_active * weight).mean())
    return loss, weight * beta_active * (1.0 - beta_active) / len(weight)


class _FlatAdam:
    """torch.optim.Adam (no weight decay, no amsgrad) on one flat numpy parameter vector.

    The vector is split into segments, each with its own step count, as torch keeps one per
    tensor; a step updates one contiguous run of segments. One pass over the moments instead
    of one per tensor: small arrays cost numpy a call each, whatever their size. The two
    moments are the two rows of one array, and so are a step's gradient and a scratch row
    (``grads``, laid out as ``flat``), so that one call moves both moments. Every view a step
    reads is made once per run of segments: at these sizes a slice costs as much as the
    arithmetic on it.
    """

    def __init__(self, flat: np.ndarray, segments: dict[str, tuple[int, int]], lr: float,
                 grads: np.ndarray, betas=(0.9, 0.999), eps=1e-8):
        self.flat, self.segments, self.grads = flat, segments, grads
        self.lr, (self.beta1, self.beta2), self.eps = lr, betas, eps
        self.moments = np.zeros((2, flat.size), flat.dtype)
        self.m, self.v = self.moments
        self._decay = np.array([[self.beta1], [self.beta2]], flat.dtype)
        self._gain = np.array([[1.0 - self.beta1], [1.0 - self.beta2]], flat.dtype)
        self._scratch = np.empty_like(flat)
        self.t = dict.fromkeys(segments, 0)
        self._plans: dict[tuple[str, ...], tuple] = {}

    def _plan(self, names: tuple[str, ...]) -> tuple:
        lo, hi = self.segments[names[0]][0], self.segments[names[-1]][1]
        scratch = self._scratch[lo:hi]
        # Each segment's part of the scratch row, and of every merge of neighbours (the
        # segments of one step count share their scalars: one call, not one per segment).
        parts = {(i, j): scratch[self.segments[names[i]][0] - lo:self.segments[names[j]][1] - lo]
                 for i in range(len(names)) for j in range(i, len(names))}
        plan = (self.grads[:, lo:hi], self.moments[:, lo:hi], self.m[lo:hi], self.v[lo:hi],
                scratch, self.flat[lo:hi], parts)
        self._plans[names] = plan
        return plan

    def step(self, names: tuple[str, ...]) -> None:
        """Adam on the segments ``names`` (contiguous, in order): ``grads[0]`` holds their flat
        gradient, ``grads[1]`` is scratch; both rows are overwritten."""
        grad_pair, moments, m, v, scratch, flat, parts = (self._plans.get(names)
                                                          or self._plan(names))
        grad, grad_sq = grad_pair
        np.multiply(grad, grad, out=grad_sq)
        grad_pair *= self._gain  # (1 − β1)·g, (1 − β2)·g²
        moments *= self._decay  # m ← β1·m + (1 − β1)·g, v ← β2·v + (1 − β2)·g² (torch's)
        moments += grad_pair
        # torch's θ −= lr/(1 − β1ᵗ) · m / (√v / √(1 − β2ᵗ) + ε), with √(1 − β2ᵗ) taken out of
        # the denominator: θ −= lr·√(1 − β2ᵗ)/(1 − β1ᵗ) · m / (√v + ε·√(1 − β2ᵗ)), so that the
        # per-segment numbers are scalars on runs of segments of equal step count.
        runs = []  # (the run's scratch, √(1 − β2ᵗ), 1 − β1ᵗ)
        first = t_run = None
        ts = self.t
        for i, name in enumerate(names):
            t = ts[name] = ts[name] + 1
            if t != t_run:
                if first is not None:
                    runs.append((parts[first, i - 1], t_run))
                first, t_run = i, t
        runs.append((parts[first, len(names) - 1], t_run))
        denom = np.sqrt(v, out=scratch)
        scalars = []
        for part, t in runs:
            root = math.sqrt(1.0 - self.beta2 ** t)
            part += np.float32(self.eps * root)
            scalars.append((part, np.float32(self.lr * root / (1.0 - self.beta1 ** t))))
        update = np.divide(m, denom, out=denom)
        for part, scale in scalars:
            part *= scale
        flat -= update


def _linear_blocks(layers: list[nn.Linear], flat: torch.Tensor) -> list[np.ndarray]:
    """Move each layer's weight and bias into one block of ``flat``, ``[in + 1, out]``: Wᵀ over
    bᵀ, so that a layer is one matmul of its input with a column of ones (no bias add) and its
    gradient one matmul too. The parameters become views of the blocks (a weight is then a
    transposed view; torch does not mind)."""
    blocks, at = [], 0
    with torch.no_grad():
        for layer in layers:
            n_in, n_out = layer.in_features, layer.out_features
            block = flat[at:at + (n_in + 1) * n_out].view(n_in + 1, n_out)
            block[:n_in].copy_(layer.weight.T)
            block[n_in].copy_(layer.bias)
            layer.weight.data = block[:n_in].T
            layer.bias.data = block[n_in]
            blocks.append(block.numpy())
            at += block.numel()
    return blocks


def _layers(net: OptionNetwork) -> list[nn.Linear]:
    """The option network's linear layers in the flat vector's order: Q head, trunk, β head
    (each step's tensors contiguous: the value step's Q head and trunk, the termination step's
    trunk and β head)."""
    return [net.q_head, *linears(net.trunk), net.beta_head]


class _Pass:
    """One forward pass of an option network over ``rows`` rows into buffers of its own, and
    its backward over the first rows, as lists of (array, view) made once: a step then spends
    no time slicing.

    Each layer's input carries a last column of ones (the bias's row of the ``[in + 1, out]``
    blocks), set here once. ``x``: an input to read from instead of a buffer of its own (the
    target network reads the online pass's s′ rows).
    """

    def __init__(self, net: "_Network", rows: int, x: np.ndarray | None = None):
        def zeros(*shape):
            return np.zeros(shape, np.float32)
        if x is None:
            x = zeros(rows, net.in_dim + 1)
            x[:, -1] = 1.0
        self.x, self.x_in = x, x[:, :-1]
        self.z = [zeros(rows, w) for w in net.widths]  # pre-activations
        self.h = [zeros(rows, w + 1) for w in net.widths]  # activations, and the ones
        for h in self.h:
            h[:, -1] = 1.0
        self.layers = [(w, z, h, h[:, :-1]) for w, z, h in zip(net.layers, self.z, self.h)]
        self.last = self.h[-1] if self.h else x
        self.q = zeros(rows, net.n_options)
        self.beta = zeros(rows, net.n_options)
        self.d_out = zeros(rows, net.n_options)  # d loss / d (a head's linear output)
        self.dh = [zeros(rows, w) for w in net.widths]  # d loss / d h, then d loss / d z
        self.net = net

    def backward_plan(self, rows: int, head: int) -> tuple:
        """What :meth:`_Network.backward` reads, for the first ``rows`` rows and the head
        ``head`` (0: Q, −1: β): (the head's gradient matmul, then per layer from the last)."""
        net = self.net
        inputs = [self.x[:rows]] + [h[:rows] for h in self.h]
        head_w = net.q_head if head == 0 else net.beta_head
        layers, w_next = [], head_w
        for i in reversed(range(len(net.layers))):
            layers.append((w_next[:-1].T, self.dh[i][:rows], self.z[i][:rows],
                           self.h[i][:rows, :-1], inputs[i].T, net.grads[1 + i]))
            w_next = net.layers[i]
        return (inputs[-1].T, net.grads[head]), layers


class _Network:
    """An option network as numpy ``[in + 1, out]`` blocks on its parameters' memory (so Adam's
    steps and ``load_state_dict`` show through), its forward and backward into a :class:`_Pass`.
    """

    def __init__(self, net: OptionNetwork, blocks: list[np.ndarray],
                 grads: list[np.ndarray] | None = None):
        self.q_head, *self.layers, self.beta_head = blocks
        self.grads = grads  # each block's gradient, same layout (None: no backward)
        self.q_tanh = net.q_tanh
        act = ACTIVATIONS[net.activation]
        self.act, self.derivative = act.numpy, act.derivative
        self.in_dim = blocks[0].shape[0] - 1 if not self.layers else self.layers[0].shape[0] - 1
        self.widths = [w.shape[1] for w in self.layers]
        self.n_options = net.n_options

    def hidden(self, s: _Pass) -> np.ndarray:
        """The trunk on ``s.x``; returns the last hidden layer with its ones column."""
        h, act = s.x, self.act
        for w, z, out, out_act in s.layers:
            np.dot(h, w, out=z)
            act(z, out=out_act)
            h = out
        return h

    def q(self, h: np.ndarray, out: np.ndarray) -> np.ndarray:
        """Q(s, ·) on the last hidden layer ``h`` (linear, or tanh with ``q_tanh``)."""
        np.dot(h, self.q_head, out=out)
        if self.q_tanh:
            np.tanh(out, out=out)
        return out

    def beta(self, h: np.ndarray, out: np.ndarray) -> np.ndarray:
        """β(s, ·) on the last hidden layer ``h``: networks.sigmoid, 1 / (1 + exp(−x)), in place."""
        np.dot(h, self.beta_head, out=out)
        np.negative(out, out=out)
        np.exp(out, out=out)
        out += ONE  # 0-d arrays: a Python float costs the call more than its arithmetic
        return np.divide(ONE, out, out=out)

    def backward(self, plan: tuple, d_out: np.ndarray) -> None:
        """The gradients of the trunk and of a head from d loss / d (the head's linear output),
        along a :meth:`_Pass.backward_plan`, into ``grads``."""
        (last_t, head_grad), layers = plan
        np.matmul(last_t, d_out, out=head_grad)
        d, derivative = d_out, self.derivative
        for w_t, dh, z, h, input_t, grad in layers:
            np.matmul(d, w_t, out=dh)
            np.multiply(dh, derivative(z, h), out=dh)  # now d loss / d z
            np.matmul(input_t, dh, out=grad)
            d = dh


class _ValuePass:
    """A value step's buffers for one minibatch size: the online network on s and s′ at once,
    the target network on the s′ rows, the backward over the s rows; and the views that a step
    reads, as flat tuples (each Python lookup between numpy calls costs a step time)."""

    def __init__(self, net: _Network, target: _Network, batch: int):
        self.online = online = _Pass(net, 2 * batch)
        self.obs, self.next_obs = online.x_in[:batch], online.x_in[batch:]
        self.target = tgt = _Pass(target, batch, x=online.x[batch:])
        self.q, self.q_next = online.q[:batch], online.q[batch:]
        self.last_next, self.beta_next = online.last[batch:], online.beta[batch:]
        self.d_q = online.d_out[:batch]
        # Scratch for the target's discount and the loss's y − Q: an allocation costs a step
        # as much as a numpy call.
        self.discount = np.zeros(batch, np.float32)
        self.diff = np.zeros((batch, net.n_options), np.float32)
        self.plan = online.backward_plan(batch, head=0)
        # Both trunks as (input, block, pre-activation, activation) in the order they run.
        self.trunks = tuple((h, w, z, out_act) for s in (online, tgt)
                            for h, (w, z, _, out_act) in zip([s.x, *s.h], s.layers))
        self.heads = ((online.last, net.q_head, online.q), (tgt.last, target.q_head, tgt.q))


class _TerminationPass:
    """A termination step's buffers for one batch size."""

    def __init__(self, net: _Network, rows: int):
        self.online = _Pass(net, rows)
        self.index = np.arange(rows)
        self.plan = self.online.backward_plan(rows, head=-1)


class OptionSteps:
    """Algorithm 2's option-value step and Eq. (5)'s termination step on ``net`` (numpy, Adam).

    ``net``'s parameters are moved into one flat buffer (Q head, trunk, β head, in that order,
    so that each step's tensors are contiguous), each layer as one ``[in + 1, out]`` block;
    ``target``'s into a buffer of its own, alike. The modules keep working as before. The steps
    reuse preallocated float32 buffers: at a 2 × 32 network numpy's cost is per call, not per
    number, so a step is as cheap as its count of numpy calls.
    """

    def __init__(self, net: OptionNetwork, target: OptionNetwork, lr: float,
                 separate_optimizers: bool = False):
        layers = _layers(net)
        sizes = [(m.in_features + 1) * m.out_features for m in layers]
        flat = torch.zeros(sum(sizes))
        blocks = _linear_blocks(layers, flat)
        # Row 0: the gradient, laid out as ``flat``; row 1: Adam's scratch for g².
        self._grad = np.zeros((2, flat.numel()), np.float32)
        grads, at = [], 0
        for block, size in zip(blocks, sizes):
            grads.append(self._grad[0, at:at + size].reshape(block.shape))
            at += size
        n_trunk = len(layers) - 2
        ends = np.cumsum(sizes).tolist()
        self.segments = {"q": (0, ends[0]), "trunk": (ends[0], ends[n_trunk]),
                         "beta": (ends[n_trunk], ends[-1])}
        self.net = _Network(net, blocks, grads)
        target_flat = torch.zeros(sum(sizes))
        self.target = _Network(target, _linear_blocks(_layers(target), target_flat))
        self.target_flat = target_flat.numpy()  # the compiled step's view (a3c_ptf/option_kernel.py)
        self.q_tanh = net.q_tanh
        self.adam = _FlatAdam(flat.numpy(), self.segments, lr, self._grad)
        # The authors' two optimizers: the trunk then has one set of moments per loss.
        self.beta_adam = (_FlatAdam(flat.numpy(), self.segments, lr, self._grad)
                          if separate_optimizers else self.adam)
        self._passes: dict[tuple, _ValuePass | _TerminationPass] = {}

    def _pass(self, kind, rows: int):
        got = self._passes.get((kind, rows))
        if got is None:
            if len(self._passes) > 64:  # rollout batches of many sizes (PPO): keep it bounded
                self._passes.clear()
            got = self._passes[kind, rows] = (
                _ValuePass(self.net, self.target, rows) if kind is _ValuePass
                else _TerminationPass(self.net, rows))
        return got

    def value_step(self, obs, rewards, next_obs, terminated, masks, gamma: float,
                   double_max: bool = False) -> float:
        """One Alg. 2 step on a minibatch; returns Σ m (y − Q)² / B before the step."""
        net = self.net
        v = self._pass(_ValuePass, len(rewards))
        v.obs[...] = obs
        v.next_obs[...] = next_obs
        act, dot = net.act, np.dot  # forward: contiguous rows (dot's call is cheaper)
        for h, w, z, out_act in v.trunks:
            dot(h, w, out=z)
            act(z, out=out_act)
        for h, w, q in v.heads:
            dot(h, w, out=q)
            if self.q_tanh:
                np.tanh(q, out=q)
        beta_next = net.beta(v.last_next, v.beta_next)
        q_target_next = v.target.q
        d_q = v.d_q
        u = option_value_upon_arrival(q_target_next, beta_next, v.q_next, double_max, out=d_q)
        y = option_value_target(rewards, terminated, u, gamma, out=d_q, discount=v.discount)
        loss, d_q = option_value_loss(v.q, y, masks, out=d_q, diff=v.diff)
        if self.q_tanh:  # through tanh: d/dz tanh z = 1 − tanh² z
            d_q *= 1.0 - v.q * v.q
        net.backward(v.plan, d_q)
        self.adam.step(("q", "trunk"))
        return loss

    def termination_step(self, next_obs, options, xi: float | str | None) -> float:
        """One Eq. (5) step on arrived non-terminal transitions, ξ as :func:`termination_xi`.

        Returns the surrogate mean(β(s′, o)·(A(s′, o) + ξ)) before the step.
        """
        net = self.net
        t = self._pass(_TerminationPass, len(options))
        s = t.online
        s.x_in[...] = next_obs
        h = net.hidden(s)
        q, beta = net.q(h, s.q), net.beta(h, s.beta)
        weight = option_advantage(q, options) + termination_xi(q, xi)
        loss, d_active = termination_loss(beta[t.index, options], weight)
        d_logit = s.d_out
        d_logit.fill(0.0)
        d_logit[t.index, options] = d_active
        net.backward(t.plan, d_logit)
        self.beta_adam.step(("trunk", "beta"))
        return loss
