#!/usr/bin/env python3
"""What a compiled option-value step would buy the learner: numpy's step, its matmuls alone, numba.

  python benchmarks/compiled_learner.py [--tasks grid-gprime pinball-gprime] [--updates 10000]

Issue 16's learner target is 20,000 option-value updates/s on one core; ``OptionSteps`` makes
each update in ~45 numpy calls (``a3c_ptf/option_steps.py``). This prints, per task, on the
option network a run builds (``benchmarks/option_learner.py``'s ``learner_for``), one process,
one thread, CPU time per update, best of ``--repeats``:

- ``numpy value_step``: the learner's step, as it runs;
- ``its 14 matmuls alone``: the step's ``np.dot``/``np.matmul`` calls on its own buffers, nothing
  else: a floor for any implementation that calls the same BLAS;
- ``numba value_step``: the same step (Eq. (3), Alg. 2 l. 5–6, the backward and torch's Adam)
  as one compiled function, if numba is installed (``pip install -r requirements-bench.txt``).
  It covers the default option network only (two relu layers, a linear Q head, the plain max
  of Eq. (3)) and is checked against the numpy step: the largest parameter difference after
  20 identical steps is printed. The project does not use it; this measures whether it would
  pay.

The load average is printed before and after: compare figures from one sitting only.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from a3c_ptf.networks import ACTIVATIONS  # noqa: E402
from option_learner import best_per_call, learner_for, load  # noqa: E402
from workers.option_learner import learner_process_setup  # noqa: E402

try:
    from numba import njit
except ImportError:  # optional: requirements-bench.txt
    njit = None


def _relu_into(z, h):
    """h[:, :-1] = relu(z); h's last column (the ones) untouched."""
    for i in range(z.shape[0]):
        for j in range(z.shape[1]):
            h[i, j] = z[i, j] if z[i, j] > 0.0 else 0.0


def _relu_back(d, z):
    """d ← d·relu′(z), in place."""
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            if z[i, j] <= 0.0:
                d[i, j] = 0.0


def _value_step(flat, target, ends, shapes, x, tx, h1, h2, th1, th2, obs, next_obs, rewards,
                terminated, masks, gamma, grad, moments, counts, lr, beta1, beta2, eps):
    """One Alg. 2 step on the flat parameters (OptionSteps' layout: Q head, layer 1, layer 2,
    β head, each [in + 1, out]); returns Σ m (y − Q)² / B before the step."""
    b = obs.shape[0]
    w_q = flat[ends[0]:ends[1]].reshape(shapes[0])
    w_1 = flat[ends[1]:ends[2]].reshape(shapes[1])
    w_2 = flat[ends[2]:ends[3]].reshape(shapes[2])
    w_b = flat[ends[3]:ends[4]].reshape(shapes[3])
    t_q = target[ends[0]:ends[1]].reshape(shapes[0])
    t_1 = target[ends[1]:ends[2]].reshape(shapes[1])
    t_2 = target[ends[2]:ends[3]].reshape(shapes[2])
    x[:b, :-1] = obs
    x[b:, :-1] = next_obs
    tx[:, :-1] = next_obs
    z1 = np.dot(x, w_1)
    _relu_into(z1, h1)
    z2 = np.dot(h1, w_2)
    _relu_into(z2, h2)
    q = np.dot(h2, w_q)
    logit_next = np.dot(h2[b:], w_b)
    tz1 = np.dot(tx, t_1)
    _relu_into(tz1, th1)
    tz2 = np.dot(th1, t_2)
    _relu_into(tz2, th2)
    q_target = np.dot(th2, t_q)
    n = q.shape[1]
    d_q = np.empty((b, n), np.float32)
    loss = 0.0
    for i in range(b):
        best = q_target[i, 0]
        for o in range(1, n):
            best = max(best, q_target[i, o])
        discount = np.float32(gamma) * (np.float32(1.0) - terminated[i])
        for o in range(n):
            beta = np.float32(1.0) / (np.float32(1.0) + np.exp(-logit_next[i, o]))
            y = rewards[i] + discount * (q_target[i, o] + beta * (best - q_target[i, o]))
            diff = q[i, o] - y
            g = masks[i, o] * diff
            loss += g * diff
            d_q[i, o] = g * np.float32(2.0 / b)
    grad[ends[0]:ends[1]] = np.dot(h2[:b].T, d_q).ravel()
    d2 = np.dot(d_q, w_q[:-1].T)
    _relu_back(d2, z2[:b])
    grad[ends[2]:ends[3]] = np.dot(h1[:b].T, d2).ravel()
    d1 = np.dot(d2, w_2[:-1].T)
    _relu_back(d1, z1[:b])
    grad[ends[1]:ends[2]] = np.dot(x[:b].T, d1).ravel()
    # torch's Adam on the Q head and the trunk, each with its own step count.
    for segment, (lo, hi) in enumerate(((ends[0], ends[1]), (ends[1], ends[3]))):
        counts[segment] += 1
        root = np.sqrt(1.0 - beta2 ** counts[segment])
        step = np.float32(lr * root / (1.0 - beta1 ** counts[segment]))
        floor = np.float32(eps * root)
        for k in range(lo, hi):
            m = beta1 * moments[0, k] + np.float32(1.0 - beta1) * grad[k]
            v = beta2 * moments[1, k] + np.float32(1.0 - beta2) * grad[k] * grad[k]
            moments[0, k], moments[1, k] = m, v
            flat[k] -= step * m / (np.sqrt(v) + floor)
    return loss / b


if njit is not None:  # the helpers first: the step calls them as compiled functions
    _relu_into, _relu_back = njit(cache=True)(_relu_into), njit(cache=True)(_relu_back)
    _KERNEL = njit(cache=True)(_value_step)


class CompiledValueStep:
    """``OptionSteps.value_step`` of the default option network as one numba function, on a
    copy of its parameters and Adam state (it never writes the learner's own)."""

    def __init__(self, steps, batch: int):
        net = steps.net
        if len(net.layers) != 2 or steps.q_tanh or net.act is not ACTIVATIONS["relu"].numpy:
            raise ValueError("the compiled step covers the default option network only "
                             "(two relu layers, a linear Q head)")
        blocks = [net.q_head, *net.layers, net.beta_head]
        self.shapes = tuple(b.shape for b in blocks)
        self.ends = np.cumsum([0] + [b.size for b in blocks]).astype(np.int64)
        self.flat = steps.adam.flat.copy()
        self.target = np.concatenate([b.ravel() for b in (steps.target.q_head,
                                                          *steps.target.layers,
                                                          steps.target.beta_head)])
        self.grad = np.zeros_like(self.flat)
        self.moments = steps.adam.moments.copy()
        self.counts = np.array([steps.adam.t["q"], steps.adam.t["trunk"]], np.int64)
        self.lr, self.beta1, self.beta2, self.eps = (np.float32(v) for v in (
            steps.adam.lr, steps.adam.beta1, steps.adam.beta2, steps.adam.eps))

        def ones(rows, width):
            return np.ones((rows, width + 1), np.float32)
        in_dim, (w1, w2) = self.shapes[1][0] - 1, (s[1] for s in self.shapes[1:3])
        self.x, self.tx = ones(2 * batch, in_dim), ones(batch, in_dim)
        self.h1, self.h2, self.th1, self.th2 = (ones(2 * batch, w1), ones(2 * batch, w2),
                                                ones(batch, w1), ones(batch, w2))

    def __call__(self, obs, rewards, next_obs, terminated, masks, gamma: float) -> float:
        return _KERNEL(self.flat, self.target, self.ends, self.shapes, self.x, self.tx,
                           self.h1, self.h2, self.th1, self.th2, obs, next_obs, rewards,
                           terminated, masks, gamma, self.grad, self.moments, self.counts,
                           self.lr, self.beta1, self.beta2, self.eps)


def matmuls_alone(steps, batch: int):
    """The numpy step's 14 matrix products on its own buffers (forward of the online network
    on s and s′, of the target on s′, the two heads, the backward's three layers × 2)."""
    from a3c_ptf.option_steps import _ValuePass
    v = steps._pass(_ValuePass, batch)
    (last_t, head_grad), layers = v.plan
    dot, matmul = np.dot, np.matmul

    def run():
        for h, w, z, _ in v.trunks:
            dot(h, w, out=z)
        for h, w, q in v.heads:
            dot(h, w, out=q)
        dot(v.last_next, steps.net.beta_head, out=v.beta_next)
        matmul(last_t, v.d_q, out=head_grad)
        d = v.d_q
        for w_t, dh, _, _, input_t, grad in layers:
            matmul(d, w_t, out=dh)
            matmul(input_t, dh, out=grad)
            d = dh
    return run


def measure(task: str, updates: int, repeats: int) -> list[tuple[str, float, str]]:
    learner = learner_for(task, 10_000)
    cfg, steps = learner.cfg, learner.steps
    batch = learner.buffer.sample(cfg.option_batch, learner.rng)
    args = (batch["obs"], batch["rewards"], batch["next_obs"], batch["terminated"],
            batch["masks"], cfg.gamma)
    out = []
    compiled = None
    if njit is not None:
        t0 = time.perf_counter()
        compiled = CompiledValueStep(steps, cfg.option_batch)
        compiled(*args)
        compile_s = time.perf_counter() - t0
        compiled = CompiledValueStep(steps, cfg.option_batch)  # the numpy step's state again
        for _ in range(20):
            steps.value_step(*args)
            compiled(*args)
        gap = float(np.abs(compiled.flat - steps.adam.flat).max())
    cpu, _ = best_per_call(lambda: steps.value_step(*args), updates, repeats)
    out.append(("numpy value_step", cpu, ""))
    cpu, _ = best_per_call(matmuls_alone(steps, cfg.option_batch), updates, repeats)
    out.append(("its 14 matmuls alone", cpu, ""))
    if compiled is not None:
        cpu, _ = best_per_call(lambda: compiled(*args), updates, repeats)
        out.append(("numba value_step", cpu, f"(first call {compile_s:.1f} s; parameters "
                                             f"within {gap:.1e} of numpy's after 20 steps)"))
    else:
        out.append(("numba value_step", float("nan"), "(numba not installed)"))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=["grid-gprime", "pinball-gprime"],
                   help="tasks whose observation size and shipped sources size the network")
    p.add_argument("--updates", type=int, default=10_000, help="calls per timing")
    p.add_argument("--repeats", type=int, default=3, help="timings per thing; the best is printed")
    ns = p.parse_args()
    learner_process_setup()
    print(f"load average {load()} (start); one process, best of {ns.repeats}", flush=True)
    for task in ns.tasks:
        for what, cpu, note in measure(task, ns.updates, ns.repeats):
            rate = f"{1 / cpu:>10,.0f} updates/s {cpu * 1e6:>8.1f} µs/update" if cpu == cpu \
                else f"{'—':>10s}"
            print(f"{task:15s} {what:22s} {rate} {note}", flush=True)
    print(f"load average {load()} (end)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
