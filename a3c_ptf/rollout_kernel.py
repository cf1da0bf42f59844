"""The workers' call-and-return (Alg. 1 l. 6 and 12), their sources and Eq. (7)'s gradient as
compiled (numba) functions.

A PTF worker plays a finished rollout's options after it (they never steer π): the option
network's forward on ``s_0 … s_T``, then, step by step, the termination draw against
β(s_{t+1}, o) and, where the option ends, the ε-greedy choice on Q(s_{t+1}, ·). In numpy and
Python that is ~25 calls of a few µs for a rollout of ~25 steps; here it is one call, which
in PTF-A3C (``play_with_sources``) also runs every source on the rollout (on the states not
found in a memo of what the fixed sources gave each state before: ``memo_sources_forward``)
and derives the applicability mask and the active sources from them. At ~25 rows each call's
fixed cost, not its arithmetic, is most of what it costs, so the worker makes as few as it can.

The draws: every choice point (an episode's start, and each step after which the active option
may end) takes one row ``(u_β, u_ε, u_o)`` of uniforms from the worker's generator. The option
ends iff ``u_β < β(s′, o)``; the new one is then uniform over the options iff ``u_ε < ε``
(``⌊u_o·n⌋``), else Q's argmax, ties broken by ``u_o`` among the maxima. One row per point,
whatever happens at it, so a rollout's rows can be drawn at once and the step-by-step path
(``--execute-options``, Deep-CAPS) draws the very same numbers.

Importing this module imports numba. The first call of each signature compiles (seconds;
:func:`warm_up` compiles the shipped sources' in ≈40 s); ``cache=True`` keeps the machine code
in ``__pycache__`` beside this file for later processes.
"""
from __future__ import annotations

import numpy as np
from numba import njit

#: The hidden activations the kernel computes, by the code it takes (a3c_ptf/networks.py names).
ACTIVATION_CODES = {"relu": 0, "relu6": 1, "tanh": 2}

# Reassociation and fused multiply-adds let the compiler vectorise the elementwise loops; the
# outputs agree with the torch network to float32 rounding, not bit for bit.
_FAST = {"reassoc", "contract"}


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _activate(out, bias, act):
    """out ← act(out + bias) in place, rows [B, out]; act −1: linear. One loop per activation, so
    that each is a plain elementwise loop the compiler vectorises."""
    rows, width = out.shape
    zero, six = np.float32(0.0), np.float32(6.0)
    if act == 0:
        for r in range(rows):
            for k in range(width):
                out[r, k] = max(out[r, k] + bias[k], zero)
    elif act == 1:
        for r in range(rows):
            for k in range(width):
                out[r, k] = min(max(out[r, k] + bias[k], zero), six)
    elif act == 2:
        for r in range(rows):
            for k in range(width):
                out[r, k] = np.tanh(out[r, k] + bias[k])
    else:
        for r in range(rows):
            for k in range(width):
                out[r, k] += bias[k]
    return out


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _dense(x, weight, bias, act):
    """act(x @ weightᵀ + bias) for rows x [B, in], weight [out, in] as torch stores it; act −1:
    linear. The product is BLAS's (numba calls it without numpy's per-call cost)."""
    return _activate(x @ weight.T, bias, act)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def _sparse_dense(x, weight_t, bias, act):
    """act(x @ weight_t + bias) for rows x [B, in], weight_t [in, out], a row at a time over the
    inputs that are not 0: the grid's observations are one-hot positions and wall flags (≈ 10
    of 53 nonzero), and for dense rows this is the product's own loop."""
    rows, inputs = x.shape
    width = weight_t.shape[1]
    out = np.zeros((rows, width), np.float32)
    for r in range(rows):
        for j in range(inputs):
            v = x[r, j]
            if v != 0:
                for k in range(width):
                    out[r, k] += v * weight_t[j, k]
    return _activate(out, bias, act)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def option_forward(x, weights, biases, act, q_weight, q_bias, beta_weight, beta_bias, q_tanh):
    """(Q [B, n], β [B, n]) of the option network on rows x [B, obs] (its trunk ``weights`` and
    ``biases``, then the linear Q head, through tanh if ``q_tanh``, and the sigmoid β head)."""
    h = x
    for i in range(len(weights)):
        h = _dense(h, weights[i], biases[i], act)
    q = _dense(h, q_weight, q_bias, 2 if q_tanh else -1)
    beta = _dense(h, beta_weight, beta_bias, -1)
    for r in range(beta.shape[0]):
        for k in range(beta.shape[1]):
            beta[r, k] = 1.0 / (1.0 + np.exp(-beta[r, k]))
    return q, beta


@njit(cache=True, nogil=True, error_model="numpy")
def epsilon_greedy(q, epsilon, u_explore, u_pick):
    """The policy over options (the paper's §3.3) on Q(s, ·): uniform iff ``u_explore < ε``
    (option ⌊u_pick·n⌋), else the argmax, ties broken uniformly by ``u_pick``."""
    n = q.shape[0]
    if u_explore < epsilon:
        return min(int(u_pick * n), n - 1)
    best, ties = q[0], 1
    for o in range(1, n):
        if q[o] > best:
            best, ties = q[o], 1
        elif q[o] == best:
            ties += 1
    pick = min(int(u_pick * ties), ties - 1)
    for o in range(n):
        if q[o] == best:
            if pick == 0:
                return o
            pick -= 1
    return n - 1  # not reached (NaN values: no maximum)


@njit(cache=True, nogil=True, error_model="numpy")
def play_options(q, beta, draws, option, epsilon, steps, option_steps):
    """Call-and-return over ``steps`` steps, Q and β on ``s_0 … s_T``: (o_0 … o_{T−1},
    β(s_t, o_t), the option active after the last step, the switches). ``draws`` has a row per
    step after which the option may end (``steps``, or one fewer if the episode ended at s_T);
    ``option`` −1: the episode's first option is chosen on Q(s_0, ·) first, from one more row
    before those. ``option_steps`` counts each option's steps, in place."""
    options = np.empty(steps, np.int64)
    active_beta = np.empty(steps, np.float32)
    switches = 0
    first = 0
    if option < 0:
        option = epsilon_greedy(q[0], epsilon, draws[0, 1], draws[0, 2])
        first = 1
    for t in range(steps):
        options[t] = option
        active_beta[t] = beta[t, option]
        option_steps[option] += 1
        d = t + first
        if d < draws.shape[0] and draws[d, 0] < beta[t + 1, option]:
            new = epsilon_greedy(q[t + 1], epsilon, draws[d, 1], draws[d, 2])
            if new != option:
                switches += 1
            option = new
    return options, active_beta, option, switches


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def sources_forward(x, first_t, weights, biases, act, head_weights, head_biases, constant,
                    discrete, std_floor, std_max, std_ceiling):
    """Every source on rows x [T, obs]: ``(probs, empty)`` [T, n, A] (``discrete``, a softmax of
    the logits head) or ``(μ, σ)`` [T, n, D], μ = tanh of the mean head and σ = softplus of the std
    head + ``std_floor``, bounded by ``std_max`` (σM/(σ + M), 0: none) and at most
    ``std_ceiling`` (0: none), as a3c_ptf/networks.py's Gaussian head and ``numpy_std``.

    The sources' layers are stacked, ``[n, out, in]`` weights and ``[n, out]`` biases per layer,
    as torch stores them; the first layer's weights also as ``first_t`` [in, n·out] (every
    source's, side by side, transposed), which is what is computed, in one pass over the rows'
    nonzero inputs. A source marked ``constant`` (its heads' weights all zero: a primitive
    policy) outputs its heads' biases in every state, so its layers after the first are not
    computed."""
    n, rows = head_weights[0].shape[0], x.shape[0]
    first = np.empty((rows, n, head_weights[0].shape[1]), np.float32)
    second = np.empty((rows, n, 0 if discrete else head_weights[-1].shape[1]), np.float32)
    last = len(head_weights) - 1
    width = biases[0].shape[1]
    hidden = _sparse_dense(x, first_t, biases[0].reshape(-1), act)
    for i in range(n):
        if constant[i]:
            for r in range(rows):
                first[r, i, :] = head_biases[0][i]
                if not discrete:
                    second[r, i, :] = head_biases[last][i]
            continue
        h = np.ascontiguousarray(hidden[:, i * width:(i + 1) * width])
        for layer in range(1, len(weights)):
            h = _dense(h, weights[layer][i], biases[layer][i], act)
        first[:, i, :] = _dense(h, head_weights[0][i], head_biases[0][i], -1)
        if not discrete:
            second[:, i, :] = _dense(h, head_weights[last][i], head_biases[last][i], -1)
    if discrete:
        for r in range(rows):
            for i in range(n):
                top = first[r, i, :].max()
                total = np.float32(0.0)
                for a in range(first.shape[2]):
                    e = np.exp(first[r, i, a] - top)
                    first[r, i, a] = e
                    total += e
                for a in range(first.shape[2]):
                    first[r, i, a] /= total
        return first, second
    for r in range(rows):
        for i in range(n):
            for d in range(first.shape[2]):
                first[r, i, d] = np.tanh(first[r, i, d])
                z = second[r, i, d]  # softplus, as numpy's logaddexp(0, z) computes it
                sigma = max(z, np.float32(0.0)) + np.log1p(np.exp(-abs(z))) + std_floor
                if std_max > 0.0:
                    sigma = sigma * std_max / (sigma + std_max)
                if std_ceiling > 0.0:
                    sigma = min(sigma, std_ceiling)
                second[r, i, d] = sigma
    return first, second


@njit(cache=True, nogil=True, error_model="numpy")
def _row_key(x, r):
    """A hash of row ``r`` of x: equal rows (−0 and 0 alike) give equal keys."""
    key = np.int64(-3750763034362895579)  # FNV-1a's offset basis, as int64 (products wrap)
    for j in range(x.shape[1]):
        v = np.float64(x[r, j])
        c = np.int64(v * 1048576.0) if abs(v) < 1e12 else np.int64(0)  # NaN, ±inf: 0
        key = (key ^ c) * np.int64(1099511628211)
    return key


@njit(cache=True, nogil=True, error_model="numpy")
def _memo_find(x, r, key, slots, keys, rows):
    """(slot, entry) of row ``r`` of x in the memo's open-addressed table: its entry, or the
    empty slot where it goes and −1 (the table is never more than half full)."""
    mask = slots.shape[0] - 1
    i = key & mask
    while True:
        e = slots[i]
        if e < 0:
            return i, -1
        if keys[i] == key:
            same = True
            for j in range(x.shape[1]):
                if rows[e, j] != x[r, j]:
                    same = False
                    break
            if same:
                return i, e
        i = (i + 1) & mask


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def memo_sources_forward(x, memo, use_memo, first_t, weights, biases, act, head_weights,
                         head_biases, constant, discrete, std_floor, std_max, std_ceiling):
    """:func:`sources_forward`, each row's outputs looked up first in ``memo`` (if ``use_memo``):
    the sources are fixed, so a state seen before gets what it got then, and only the rows not
    found are computed (and stored while there is room). ``memo`` is (slots [C] int64, −1 empty;
    keys [C] int64; rows [E, obs]; the two outputs [E, n, ·]; counts [entries, lookups, hits]),
    C ≥ 2E a power of 2. On the grid, whose observations are its few hundred cells, a rollout's
    rows are then nearly all found."""
    if not use_memo:
        return sources_forward(x, first_t, weights, biases, act, head_weights, head_biases,
                               constant, discrete, std_floor, std_max, std_ceiling)
    slots, keys, rows, memo_first, memo_second, counts = memo
    steps = x.shape[0]
    found = np.empty(steps, np.int64)
    row_keys = np.empty(steps, np.int64)
    misses = 0
    for r in range(steps):
        row_keys[r] = _row_key(x, r)
        found[r] = _memo_find(x, r, row_keys[r], slots, keys, rows)[1]
        if found[r] < 0:
            misses += 1
    counts[1] += steps
    counts[2] += steps - misses
    first = np.empty((steps, memo_first.shape[1], memo_first.shape[2]), np.float32)
    second = np.empty((steps, memo_second.shape[1], memo_second.shape[2]), np.float32)
    if misses:
        missed = np.empty(misses, np.int64)
        m = 0
        for r in range(steps):
            if found[r] < 0:
                missed[m] = r
                m += 1
        new_first, new_second = sources_forward(
            x[missed], first_t, weights, biases, act, head_weights, head_biases, constant,
            discrete, std_floor, std_max, std_ceiling)
        for m in range(misses):
            r = missed[m]
            first[r] = new_first[m]
            second[r] = new_second[m]
            if counts[0] < rows.shape[0]:
                i, e = _memo_find(x, r, row_keys[r], slots, keys, rows)
                if e < 0:  # not stored already by the same state earlier in this rollout
                    e = counts[0]
                    counts[0] += 1
                    slots[i], keys[i] = e, row_keys[r]
                    rows[e] = x[r]
                    memo_first[e] = new_first[m]
                    memo_second[e] = new_second[m]
    for r in range(steps):
        e = found[r]
        if e >= 0:
            first[r] = memo_first[e]
            second[r] = memo_second[e]
    return first, second


@njit(cache=True, nogil=True, error_model="numpy")
def source_targets(first, second, discrete, actions, options, k, active, extra):
    """The applicability mask m (Alg. 2 l. 3) and the active option's source (Eq. (7)'s target)
    of a rollout, from the sources' probabilities (``discrete``; ``second`` is then ignored) or
    ``(μ, σ)``, [T, n, ·], the executed actions [T, 1] (discrete) or [T, D], and the options o_t.

    m [T, n + extra] float32: m_i = 1 iff source i selects a_t (discrete: its most probable
    action, ties to the first; continuous: |a_d − μ_i,d| ≤ k·σ_i,d in every dimension d), or
    i = o_t if ``active``; the ``extra`` last columns are ones (``--self-option``: π selects its
    own actions). An option o_t ≥ n (π itself) marks no source column; its step's source rows
    are source n − 1's (its transfer weight is 0). Returns (m, probs_o [T, A] or μ_o [T, D],
    σ_o [T, D] (discrete: empty))."""
    rows, n, width = first.shape
    mask = np.zeros((rows, n + extra), np.float32)
    active_first = np.empty((rows, width), np.float32)
    active_second = np.empty((rows, width if not discrete else 0), np.float32)
    for t in range(rows):
        for i in range(n):
            if discrete:
                best = 0
                for a in range(1, width):
                    if first[t, i, a] > first[t, i, best]:
                        best = a
                selects = best == actions[t, 0]
            else:
                selects = True
                for d in range(width):
                    if abs(actions[t, d] - first[t, i, d]) > k * second[t, i, d]:
                        selects = False
                        break
            if selects:
                mask[t, i] = 1.0
        o = options[t]
        if active and o < n:
            mask[t, o] = 1.0
        for j in range(n, n + extra):
            mask[t, j] = 1.0
        o = min(o, n - 1)
        active_first[t, :] = first[t, o, :]
        if not discrete:
            active_second[t, :] = second[t, o, :]
    return mask, active_first, active_second


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def play_with_sources(states, draws, option, epsilon, steps, option_steps,
                      weights, biases, act, q_weight, q_bias, beta_weight, beta_bias, q_tanh,
                      s_first_t, s_weights, s_biases, s_act, head_weights, head_biases, constant,
                      discrete, std_floor, std_max, std_ceiling, actions, k, active, extra,
                      memo, use_memo, pi_first, pi_second, values, f, mode, coef, value_gate,
                      imitate_floor, imitate_std, mean_limit):
    """A PTF-A3C rollout's whole option work in one call: :func:`option_forward` on
    ``s_0 … s_T``, :func:`play_options`, :func:`memo_sources_forward` and :func:`source_targets`
    on ``s_0 … s_{T−1}``, Eq. (7)'s term at π's outputs ``pi_first``, ``pi_second``
    (:func:`played_transfer`; none where ``pi_first`` has no rows) and the rollout's means.
    Returns (o_t, β(s_t, o_t), the option active after the last step, the switches, Q, the
    sources' two outputs, m, the active sources' two, (w_t, G_1, G_2, L_H), [mean Q, mean
    spread (largest − smallest), mean β(s_t, o_t), mean w_t, mean gate, mean V(s_t)])."""
    q, beta = option_forward(states, weights, biases, act, q_weight, q_bias, beta_weight,
                             beta_bias, q_tanh)
    options, active_beta, last, switches = play_options(q, beta, draws, option, epsilon, steps,
                                                        option_steps)
    outs = memo_sources_forward(states[:steps], memo, use_memo, s_first_t, s_weights, s_biases,
                                s_act, head_weights, head_biases, constant, discrete, std_floor,
                                std_max, std_ceiling)
    mask, chosen, chosen_std = source_targets(outs[0], outs[1], discrete, actions, options, k,
                                              active, extra)
    n = head_weights[0].shape[0]
    w, grad_first, grad_second, l_transfer, gate_sum = played_transfer(
        options, active_beta, q, values, n, extra, chosen, chosen_std, pi_first, pi_second,
        discrete, f, mode, coef, value_gate, imitate_floor, imitate_std, mean_limit)
    stats = np.zeros(6, np.float64)
    for t in range(steps):
        top, bottom = q[t, 0], q[t, 0]
        for o in range(q.shape[1]):
            stats[0] += q[t, o]
            top, bottom = max(top, q[t, o]), min(bottom, q[t, o])
        stats[1] += top - bottom
        stats[2] += active_beta[t]
        stats[3] += w[t]
    for t in range(values.shape[0]):
        stats[5] += values[t]
    stats[0] /= max(steps * q.shape[1], 1)
    stats[1] /= max(steps, 1)
    stats[2] /= max(steps, 1)
    stats[3] /= max(steps, 1)
    stats[4] = gate_sum / max(steps, 1)
    stats[5] = stats[5] / values.shape[0] if values.shape[0] else np.nan
    return (options, active_beta, last, switches, q, outs, mask, (chosen, chosen_std),
            (w, grad_first, grad_second, l_transfer), stats)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def played_transfer(options, active_beta, q, values, n, extra, chosen, chosen_std, pi_first,
                    pi_second, discrete, f, mode, coef, value_gate, std_floor, imitate_std,
                    mean_limit):
    """Eq. (7)'s term on a played rollout: the weights w_t = f(β_o, t)·g_t, and coef ×
    the gradient of mean_t w_t H(π_o‖π)_t at π's outputs (:func:`categorical_transfer` on
    log π, ``pi_first``; :func:`gaussian_transfer` on μ, σ; none where ``pi_first`` has no rows).

    f(β_o, t) by ``mode`` (a3c_ptf/transfer.py ``TRANSFER_WEIGHTS``): 0 f(1 − β(s_t, o_t)),
    1 f, 2 one, 3 zero. The gate g_t is 0 where ``value_gate`` and Q(s_t, o_t) ≤ V(s_t)
    (``values``), or where o_t ≥ n is π's own option (``extra``), else 1. A Gaussian source's
    σ is taken as at least ``std_floor`` (0: as it is) and, unless ``imitate_std``, at least
    π's; its μ clamped into ±``mean_limit`` where that is < 1. Returns (w, G_1, G_2 (discrete:
    empty), L_H = Σ_t w_t H_t / T, Σ_t g_t)."""
    steps = options.shape[0]
    w = np.empty(steps, np.float32)
    f32 = np.float32(f)
    gate_sum = 0.0
    for t in range(steps):
        o = options[t]
        if mode == 0:
            w[t] = (np.float32(1.0) - active_beta[t]) * f32
        elif mode == 1:
            w[t] = f32
        else:
            w[t] = np.float32(1.0) if mode == 2 else np.float32(0.0)
        gate = np.float32(1.0)
        if (value_gate and not q[t, o] > values[t]) or (extra and o >= n):
            gate = np.float32(0.0)
        w[t] *= gate
        gate_sum += gate
    rows = pi_first.shape[0]
    scale = coef / max(steps, 1)
    if rows == 0:
        return w, pi_first, pi_second, 0.0, gate_sum
    if discrete:
        grad, l_transfer = categorical_transfer(pi_first, chosen, w, scale)
        return w, grad, np.empty((rows, 0), np.float32), l_transfer, gate_sum
    mean, std = chosen, chosen_std
    if std_floor > 0.0 or not imitate_std or mean_limit < 1.0:
        mean, std = chosen.copy(), chosen_std.copy()
        floor, limit = np.float32(std_floor), np.float32(mean_limit)
        for t in range(rows):
            for d in range(mean.shape[1]):
                if std_floor > 0.0:
                    std[t, d] = max(std[t, d], floor)
                if not imitate_std:
                    std[t, d] = max(std[t, d], pi_second[t, d])
                if mean_limit < 1.0:
                    mean[t, d] = min(max(mean[t, d], -limit), limit)
    grad_mu, grad_sigma, l_transfer = gaussian_transfer(pi_first, pi_second, mean, std, w, scale)
    return w, grad_mu, grad_sigma, l_transfer, gate_sum


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def categorical_transfer(log_pi, probs, weights, scale):
    """Eq. (7)'s term on π's normalised logits z = log π [B, A], the active sources' π_o:
    (G = scale·w_t·(π − π_o), ∂(scale·Σ_t w_t H_t)/∂z; Σ_t w_t H_t / B), H_t = −Σ_a π_o log π."""
    rows, width = log_pi.shape
    grad = np.empty((rows, width), np.float32)
    total = 0.0
    for t in range(rows):
        h = np.float32(0.0)
        w = scale * weights[t]
        for a in range(width):
            h -= probs[t, a] * log_pi[t, a]
            grad[t, a] = w * (np.exp(log_pi[t, a]) - probs[t, a])
        total += weights[t] * h
    return grad, total / max(rows, 1)


@njit(cache=True, nogil=True, fastmath=_FAST, error_model="numpy")
def gaussian_transfer(mu, sigma, source_mean, source_std, weights, scale):
    """Eq. (7)'s term on π's N(μ, σ) [B, D] and the active sources' N(μ_o, σ_o): (G_μ, G_σ;
    Σ_t w_t H_t / B), H_t = Σ_d log σ + ½ log 2π + (σ_o² + (μ_o − μ)²)/(2σ²), G_μ =
    scale·w_t·(μ − μ_o)/σ² and G_σ = scale·w_t·(1/σ − (σ_o² + (μ_o − μ)²)/σ³)."""
    rows, width = mu.shape
    grad_mu = np.empty((rows, width), np.float32)
    grad_sigma = np.empty((rows, width), np.float32)
    half_log_2pi = 0.5 * np.log(2.0 * np.pi)
    total = 0.0
    for t in range(rows):
        h = 0.0
        w = scale * weights[t]
        for d in range(width):
            var = sigma[t, d] * sigma[t, d]
            diff = mu[t, d] - source_mean[t, d]
            spread = source_std[t, d] * source_std[t, d] + diff * diff
            h += np.log(sigma[t, d]) + half_log_2pi + spread / (2.0 * var)
            grad_mu[t, d] = w * diff / var
            grad_sigma[t, d] = w * (1.0 - spread / var) / sigma[t, d]
        total += weights[t] * h
    return grad_mu, grad_sigma, total / max(rows, 1)


def warm_up() -> None:
    """Compile (or load from the cache) the signatures the shipped sources' runs use: option
    trunks of one and two hidden layers, sources of two, discrete and Gaussian (other shapes
    compile on their first call)."""
    zeros, ones = np.zeros, np.ones
    x = zeros((3, 2), np.float32)
    options = zeros(3, np.int64)
    head = zeros((2, 2), np.float32), zeros(2, np.float32)
    nets = [(tuple(zeros((2, 2), np.float32) for _ in range(d)),
             tuple(zeros(2, np.float32) for _ in range(d)), 0, *head, *head, False)
            for d in (1, 2)]
    for net in nets:
        q, beta = option_forward(x, *net)
    for heads, actions in ((1, zeros((3, 1), np.int64)), (2, zeros((3, 2), np.float32))):
        stack = (zeros((2, 2), np.float32), tuple(zeros((1, 2, 2), np.float32) for _ in range(2)),
                 tuple(zeros((1, 2), np.float32) for _ in range(2)), 0,
                 tuple(zeros((1, 2, 2), np.float32) for _ in range(heads)),
                 tuple(zeros((1, 2), np.float32) for _ in range(heads)),
                 zeros(1, np.bool_), heads == 1, 1e-5, 0.0, 0.0)
        outs = sources_forward(x, *stack)
        source_targets(*outs, heads == 1, actions, options, 1.0, True, 0)
        memo = (np.full(2, -1, np.int64), zeros(2, np.int64), zeros((1, 2), np.float32),
                zeros((1, 1, 2), np.float32), zeros((1, 1, 2 if heads == 2 else 0), np.float32),
                zeros(3, np.int64))
        for net in nets:
            for use_memo in (True, False):
                pi = ones((3, 2), np.float32)
                play_with_sources(zeros((4, 2), np.float32), zeros((3, 3)), 0, 0.5, 3,
                                  zeros(2, np.int64), *net, *stack, actions, 1.0, True, 0,
                                  memo, use_memo, pi, ones((3, 2 if heads == 2 else 0), np.float32),
                                  ones(3, np.float32), 0.5, 0, 1.0, False, 0.0, True, 1.0)
    play_options(q, beta, zeros((2, 3)), 0, 0.5, 2, zeros(2, np.int64))
    rows = ones((3, 2), np.float32)
    categorical_transfer(rows, rows, ones(3, np.float32), 0.5)
    gaussian_transfer(rows, rows, rows, rows, ones(3, np.float32), 0.5)
