"""f(t), f(β, t) and the cross-entropies of the transfer term (paper Eq. (7), Alg. 1 l. 18), by hand."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.distributions import Categorical, Normal

from a3c_ptf.transfer import (
    TRANSFER_WEIGHTS,
    cross_entropy_categorical,
    cross_entropy_gaussian,
    f_time,
    transfer_loss,
    transfer_weight,
)


def test_f_time():
    # (1 + tanh 3)/2 = (1 + 0.995055)/2 = 0.997527; (1 + tanh 0)/2 = 0.5; (1 + tanh(−3))/2 = 0.002473
    assert f_time(0) == pytest.approx(0.997527, abs=1e-6)
    assert f_time(3000) == 0.5
    assert f_time(6000) == pytest.approx(0.002473, abs=1e-6)
    assert f_time(3000, c=0.002) == pytest.approx(0.002473, abs=1e-6)
    np.testing.assert_allclose(f_time(np.array([0, 3000, 6000])), [0.997527, 0.5, 0.002473], atol=1e-6)


def test_transfer_weight_each_mode():
    beta = torch.tensor([0.2, 0.6], requires_grad=True)  # a tensor with a graph: taken detached
    assert TRANSFER_WEIGHTS == ("ptf", "time", "constant", "none")
    w = transfer_weight(beta, 3000, "ptf")
    assert isinstance(w, np.ndarray) and w.dtype == np.float32
    np.testing.assert_allclose(w, [0.4, 0.2], rtol=1e-6)  # 0.5·(1 − β)
    np.testing.assert_allclose(transfer_weight(beta.detach().numpy(), 3000, "ptf"), w)
    np.testing.assert_array_equal(transfer_weight(beta, 3000, "time"), [0.5, 0.5])
    np.testing.assert_array_equal(transfer_weight(beta, 3000, "constant"), [1.0, 1.0])
    np.testing.assert_array_equal(transfer_weight(beta, 3000, "none"), [0.0, 0.0])
    with pytest.raises(ValueError, match="constant"):
        transfer_weight(beta, 0, "kl")


SOURCE_PROBS = torch.tensor([[0.5, 0.5, 0.0], [0.0, 1.0, 0.0]])
LOGITS = torch.tensor([[math.log(0.25), math.log(0.25), math.log(0.5)], [0.0, 0.0, 0.0]])


def test_cross_entropy_categorical():
    # row 0: −2·0.5·ln 0.25 = ln 4 = 1.386294; row 1: −ln(1/3) = ln 3 = 1.098612
    expected = torch.tensor([math.log(4.0), math.log(3.0)])
    torch.testing.assert_close(cross_entropy_categorical(SOURCE_PROBS, LOGITS), expected)
    # logits need not be normalised
    torch.testing.assert_close(cross_entropy_categorical(SOURCE_PROBS, LOGITS + 5.0), expected)


def test_cross_entropy_gaussian_by_hand():
    # d0: N_o(0, 1) vs N(1, 2): ln 2 + ½ ln 2π + (1 + 1)/(2·4) = 0.693147 + 0.918939 + 0.25 = 1.862086
    # d1: N_o(0.5, 0.5) vs N(0.5, 0.5): ln 0.5 + 0.918939 + 0.25/0.5 = 0.725792 (= the entropy)
    h = cross_entropy_gaussian(torch.tensor([[0.0, 0.5]]), torch.tensor([[1.0, 0.5]]),
                               torch.tensor([[1.0, 0.5]]), torch.tensor([[2.0, 0.5]]))
    torch.testing.assert_close(h, torch.tensor([1.862086 + 0.725792]), atol=1e-5, rtol=0)


def test_cross_entropy_gaussian_equals_entropy_for_equal_distributions():
    mean, std = torch.tensor([[0.3, -0.2]]), torch.tensor([[0.7, 1.3]])
    h = cross_entropy_gaussian(mean, std, mean, std)
    torch.testing.assert_close(h, Normal(mean, std).entropy().sum(-1))


def test_cross_entropy_gaussian_matches_monte_carlo():
    g = torch.Generator().manual_seed(0)
    src_mean, src_std = torch.tensor([0.2, -0.4]), torch.tensor([0.5, 0.3])
    mean, std = torch.tensor([-0.1, 0.1]), torch.tensor([0.8, 0.6])
    x = src_mean + src_std * torch.randn(200_000, 2, generator=g, dtype=torch.float64)
    mc = -Normal(mean.double(), std.double()).log_prob(x).sum(-1).mean()
    closed = cross_entropy_gaussian(src_mean[None], src_std[None], mean[None], std[None])[0]
    assert abs(float(mc) - float(closed)) < 0.01


def test_transfer_loss_categorical_value_and_gradient():
    logits = LOGITS.clone().requires_grad_(True)
    source = SOURCE_PROBS.clone().requires_grad_(True)
    weights = torch.tensor([0.5, 1.0])
    loss = transfer_loss(Categorical(logits=logits, validate_args=False), (source,), weights)
    # (0.5·1.386294 + 1.0·1.098612)/2 = (0.693147 + 1.098612)/2 = 0.895880
    torch.testing.assert_close(loss, torch.tensor(0.895880), atol=1e-6, rtol=0)
    loss.backward()
    # ∂H/∂logits = softmax − π_o; row 1: [1/3, −2/3, 1/3], times weight 1.0 / B = 2
    torch.testing.assert_close(logits.grad[1], torch.tensor([1 / 6, -1 / 3, 1 / 6]))
    assert source.grad is None  # the source is held fixed


def test_transfer_loss_gaussian_value():
    mean = torch.tensor([[1.0], [0.0]], requires_grad=True)
    std = torch.tensor([[2.0], [1.0]])
    src = (torch.tensor([[0.0], [0.0]]), torch.tensor([[1.0], [1.0]]))
    loss = transfer_loss(Normal(mean, std, validate_args=False), src, torch.tensor([1.0, 0.0]))
    # only row 0 counts: 1.862086 / 2 = 0.931043
    torch.testing.assert_close(loss, torch.tensor(0.931043), atol=1e-6, rtol=0)
    loss.backward()
    # ∂/∂μ of (μ_o − μ)²/(2σ²) = (μ − μ_o)/σ² = 1/4, times 1/B = 1/8
    torch.testing.assert_close(mean.grad, torch.tensor([[0.125], [0.0]]))


# --- the scale-free variants (docs/TRANSFER.md) ----------------------------------------------
def test_the_budget_clock_halves_f_at_a_share_of_the_budget_set_by_c():
    from a3c_ptf.transfer import transfer_time

    counts = {"env_steps": 250_000, "episodes": 7, "updates": 9}
    t = transfer_time("budget", counts.get, 500_000)
    assert f_time(t, 0.001) == pytest.approx(0.5)  # c = 0.001: half way through the budget
    assert f_time(transfer_time("budget", counts.get, 1_000_000), 0.002) == pytest.approx(0.5)
    assert f_time(transfer_time("budget", {"env_steps": 0}.get, 500_000), 0.001) == \
        pytest.approx(0.997527, abs=1e-6)
    assert transfer_time("episodes", counts.get, 1) == 7
    assert transfer_time("updates", counts.get, 1) == 9


def test_a_source_std_floor_enters_the_cross_entropy_as_that_std():
    mean, std = torch.zeros(3, 2), torch.full((3, 2), 0.5)
    src_mean, src_std = torch.ones(3, 2), torch.tensor([[0.01, 0.3]] * 3)
    w = torch.ones(3)
    floored = transfer_loss(Normal(mean, std), (src_mean, src_std), w, std_floor=0.1)
    by_hand = cross_entropy_gaussian(src_mean, torch.tensor([[0.1, 0.3]] * 3), mean, std).mean()
    assert float(floored) == pytest.approx(float(by_hand))
    assert float(transfer_loss(Normal(mean, std), (src_mean, src_std), w)) < float(floored)


def _relative_step(reward_scale: float):
    """Actor grads after the policy loss (× reward_scale) plus the relative transfer gradient."""
    from a3c_ptf.transfer import apply_transfer_gradient, transfer_gradients

    torch.manual_seed(0)
    net = torch.nn.Linear(4, 3)
    params = list(net.parameters())
    obs = torch.randn(8, 4)
    dist = Categorical(logits=net(obs))
    actions = torch.tensor([0, 1, 2, 0, 1, 2, 0, 1])
    advantages = torch.linspace(-1, 1, 8) * reward_scale
    policy_loss = -(dist.log_prob(actions) * advantages).mean()
    source = torch.softmax(torch.randn(8, 3), -1)
    l_transfer = transfer_loss(dist, (source,), torch.full((8,), 0.5))
    grads = transfer_gradients(params, l_transfer, "relative")
    policy_loss.backward()
    pg = [p.grad.clone() for p in params]
    pg_norm = apply_transfer_gradient(params, grads, 0.3, 0.5)
    added = [p.grad - g for p, g in zip(params, pg)]
    return pg, pg_norm, added, [p.grad.clone() for p in params]


def _capped_step(reward_scale: float, cap: float):
    """Actor grads after the policy loss (× reward_scale) and the capped transfer gradient; the
    transfer gradient as the absolute scale would add it."""
    from a3c_ptf.transfer import apply_capped_transfer_gradient, transfer_gradients

    torch.manual_seed(0)
    net = torch.nn.Linear(4, 3)
    params = list(net.parameters())
    dist = Categorical(logits=net(torch.randn(8, 4)))
    actions = torch.tensor([0, 1, 2, 0, 1, 2, 0, 1])
    policy_loss = -(dist.log_prob(actions) * torch.linspace(-1, 1, 8) * reward_scale).mean()
    l_transfer = 2.0 * transfer_loss(dist, (torch.softmax(torch.randn(8, 3), -1),),
                                     torch.full((8,), 0.5))  # λ = 2 inside, as attach puts it
    grads = transfer_gradients(params, l_transfer, "capped")
    policy_loss.backward()
    pg = [p.grad.clone() for p in params]
    pg_norm = apply_capped_transfer_gradient(params, grads, cap)
    return pg, pg_norm, [p.grad - g for p, g in zip(params, pg)], list(grads)


def test_the_capped_transfer_gradient_is_absolute_until_the_cap():
    norm = lambda gs: float(torch.sqrt(sum(g.pow(2).sum() for g in gs)))  # noqa: E731
    pg, pg_norm, added, absolute = _capped_step(1.0, cap=1e6)  # far below the cap: as it is
    assert pg_norm == pytest.approx(norm(pg), rel=1e-5)
    for a, b in zip(added, absolute):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-7)
    # A reward 1000× smaller shrinks the policy gradient below the transfer gradient / cap:
    # the transfer gradient is then cap × ‖∇PG‖ long, along its own direction.
    pg, pg_norm, added, absolute = _capped_step(1e-3, cap=4.0)
    assert norm(absolute) > 4.0 * pg_norm
    assert norm(added) == pytest.approx(4.0 * pg_norm, rel=1e-5)
    scale = norm(added) / norm(absolute)
    for a, b in zip(added, absolute):
        torch.testing.assert_close(a, scale * b, rtol=1e-5, atol=1e-9)


def test_the_relative_transfer_gradient_is_a_share_of_the_policy_gradient():
    pg, pg_norm, added, total = _relative_step(1.0)
    norm = lambda gs: float(torch.sqrt(sum(g.pow(2).sum() for g in gs)))  # noqa: E731
    assert pg_norm == pytest.approx(norm(pg), rel=1e-5)
    assert norm(added) == pytest.approx(0.3 * 0.5 * norm(pg), rel=1e-5)  # λ · mean weight · ‖∇PG‖
    # A reward 1000× larger scales the whole gradient, not the share imitation takes: under Adam
    # (which divides out the scale) the step is the same.
    _, _, _, total_big = _relative_step(1000.0)
    for a, b in zip(total, total_big):
        torch.testing.assert_close(b, 1000.0 * a, rtol=1e-4, atol=1e-7)
    from a3c_ptf.transfer import transfer_gradients
    assert transfer_gradients([], torch.tensor(1.0), "absolute") is None


def test_without_imitating_std_the_transfer_never_narrows_pis_std():
    std = torch.full((2, 1), 0.6, requires_grad=True)
    mean = torch.tensor([[0.0], [0.0]], requires_grad=True)
    src_mean, src_std = torch.tensor([[0.0], [0.5]]), torch.full((2, 1), 0.05)
    w = torch.ones(2)
    transfer_loss(Normal(mean, std), (src_mean, src_std), w, imitate_std=False).backward()
    assert std.grad[0, 0] == pytest.approx(0.0, abs=1e-7)  # same mean: σ is left alone
    assert std.grad[1, 0] < 0  # means differ: descent widens σ
    assert mean.grad[1, 0] < 0  # ... and moves μ towards the source's 0.5
    std.grad = None
    transfer_loss(Normal(mean, std), (src_mean, src_std), w).backward()
    assert std.grad[0, 0] > 0  # the full cross-entropy narrows σ towards the source's 0.05


def test_mean_only_imitation_moves_pis_mean_and_leaves_its_std_alone():
    std = torch.full((2, 1), 0.5, requires_grad=True)
    mean = torch.tensor([[0.0], [0.0]], requires_grad=True)
    src_mean, src_std = torch.tensor([[0.0], [0.4]]), torch.full((2, 1), 0.9)  # a wide source
    transfer_loss(Normal(mean, std), (src_mean, src_std), torch.ones(2), mean_only=True).backward()
    assert std.grad is None  # σ is a constant of the loss: no pull, not even a widening one
    # d/dμ of mean_t (μ − μ_o)²/(2σ²) = (μ − μ_o)/(2σ²) per row (the mean over 2 rows): by hand.
    assert mean.grad[0, 0] == pytest.approx(0.0)
    assert mean.grad[1, 0] == pytest.approx((0.0 - 0.4) / (0.5 ** 2) / 2)


def test_a_source_mean_limit_enters_the_cross_entropy_as_the_clamped_mean():
    mean, std = torch.zeros(2, 2), torch.full((2, 2), 0.5)
    src_mean, src_std = torch.tensor([[0.999, -0.3], [-1.0, 0.95]]), torch.full((2, 2), 0.4)
    limited = transfer_loss(Normal(mean, std), (src_mean, src_std), torch.ones(2), mean_limit=0.9)
    by_hand = cross_entropy_gaussian(torch.tensor([[0.9, -0.3], [-0.9, 0.9]]), src_std, mean, std)
    assert float(limited) == pytest.approx(float(by_hand.mean()))
    assert float(transfer_loss(Normal(mean, std), (src_mean, src_std), torch.ones(2))) > float(limited)


def test_the_value_gate_keeps_the_transfer_weight_only_where_the_option_beats_v():
    from types import SimpleNamespace

    from a3c_ptf.config import Config
    from workers.policy_worker import PolicyWorker, TransferTerm

    cfg = Config(algo="ptf-a3c", task="grid-g", transfer_gate="value", transfer_weight="constant")
    q = torch.tensor([[0.5, 0.1], [0.2, 0.9], [0.3, 0.3]])
    options = torch.tensor([0, 0, 1])
    worker = SimpleNamespace(cfg=cfg, seams=SimpleNamespace(counter=lambda name: 0),
                             options=SimpleNamespace(epsilon=0.5, option_values=lambda obs: q))
    values = torch.tensor([0.4, 0.4, 0.4], requires_grad=True)
    source = (np.full((3, 4), 0.25, np.float32),)  # the active sources' π_o(·|s_t), [T, actions]
    term = PolicyWorker.transfer_term(worker, source, options, torch.zeros(3), None, values)
    # Q(s, o_t) = 0.5, 0.2, 0.3 against V = 0.4: imitation on the first step only.
    assert term.weights.tolist() == [1.0, 0.0, 0.0]
    assert term.summary["transfer_gate_open"] == pytest.approx(1 / 3)
    # The stored diagnostics: Q's mean and its spread across the options, and π's mean V.
    assert term.summary["option_value"] == pytest.approx(2.3 / 6)
    assert term.summary["option_value_spread"] == pytest.approx((0.4 + 0.7 + 0.0) / 3)
    assert term.summary["value"] == pytest.approx(0.4)
    ungated = TransferTerm(cfg, lambda name: 0, source, torch.zeros(3), 0.5)
    assert ungated.weights.tolist() == [1.0, 1.0, 1.0] and "transfer_gate_open" not in ungated.summary


def test_the_value_gate_refuses_squashed_option_values():
    from a3c_ptf.config import Config

    with pytest.raises(ValueError, match="--transfer-gate value .* --option-q-tanh"):
        Config(algo="ptf-a3c", task="grid-g", transfer_gate="value", option_q_tanh=True).validate()


@pytest.mark.parametrize("case", ["categorical", "gaussian", "floor", "no std", "mean only",
                                  "mean limit"])
def test_the_closed_form_output_gradient_has_the_cross_entropys_value_and_gradient(case):
    # transfer_output_gradients is what the workers back-propagate from π's outputs: through a
    # network it must give λ·∇L_H of the autograd cross-entropy (transfer_loss), and the same L_H.
    from a3c_ptf.transfer import transfer_output_gradients

    torch.manual_seed(3)
    discrete = case == "categorical"
    net = torch.nn.Linear(5, 3 if discrete else 4)
    obs, weights = torch.randn(7, 5), torch.rand(7)
    options = {"floor": {"std_floor": 0.3}, "no std": {"imitate_std": False},
               "mean only": {"mean_only": True}, "mean limit": {"mean_limit": 0.8}}.get(case, {})

    def dist():
        out = net(obs)
        if discrete:
            return Categorical(logits=out, validate_args=False)
        return Normal(torch.tanh(out[:, :2]), torch.nn.functional.softplus(out[:, 2:]) + 1e-5,
                      validate_args=False)
    if discrete:
        source = (torch.softmax(torch.randn(7, 3), -1),)
    else:
        source = (torch.tanh(2 * torch.randn(7, 2)), torch.rand(7, 2) * 0.6 + 0.02)
    want = transfer_loss(dist(), source, weights, **options)
    want_grads = torch.autograd.grad(2.5 * want, list(net.parameters()))
    outputs, grads, got = transfer_output_gradients(dist(), tuple(p.numpy() for p in source),
                                                    weights.numpy(), 2.5, **options)
    got_grads = torch.autograd.grad(outputs, list(net.parameters()), grads)
    assert got == pytest.approx(float(want.detach()), rel=1e-5)
    for g, w in zip(got_grads, want_grads):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("with_loss", [True, False])
def test_the_transfer_terms_backward_gives_the_gradient_of_loss_plus_lambda_l_h(with_loss):
    # Alg. 1 l. 18 under the absolute scale: TransferTerm.attach then .backward must leave the
    # gradient of loss + λ·L_H on the actor (L_H alone for an imitation step, a loss without
    # a graph), with L_H reported.
    from a3c_ptf.config import Config
    from workers.policy_worker import TransferTerm

    torch.manual_seed(1)
    net = torch.nn.Linear(5, 4)
    params = list(net.parameters())
    obs, actions = torch.randn(6, 5), torch.tensor([0, 1, 2, 3, 0, 1])
    source = (torch.softmax(torch.randn(6, 4), -1).numpy(),)
    beta = np.linspace(0.1, 0.9, 6).astype(np.float32)
    cfg = Config(algo="ptf-a3c", task="grid-g", imitation_coef=0.7)
    term = TransferTerm(cfg, lambda name: 100, source, beta, 0.5)

    def loss_of(dist):
        return -(dist.log_prob(actions) * torch.linspace(-1, 1, 6)).mean() if with_loss else \
            torch.zeros(())
    dist = Categorical(logits=net(obs), validate_args=False)
    want = loss_of(dist) + 0.7 * transfer_loss(dist, (torch.from_numpy(source[0]),),
                                               torch.from_numpy(term.weights))
    want_grads = torch.autograd.grad(want, params)
    dist = Categorical(logits=net(obs), validate_args=False)
    report = {}
    term.attach(dist, params, report)
    term.backward(loss_of(dist))
    for p, w in zip(params, want_grads):
        torch.testing.assert_close(p.grad, w, rtol=1e-5, atol=1e-7)
    assert report["transfer_loss"] == pytest.approx(
        float(transfer_loss(dist, (torch.from_numpy(source[0]),),
                            torch.from_numpy(term.weights)).detach()), rel=1e-5)


@pytest.mark.parametrize("with_loss", [True, False])
@pytest.mark.parametrize("gaussian", [False, True])
def test_backward_with_roots_leaves_torchs_own_gradients_bit_for_bit(with_loss, gaussian):
    # The straight call into autograd's engine must be torch.autograd.backward's, checks aside.
    from a3c_ptf.transfer import backward_with_roots

    torch.manual_seed(3)
    net = torch.nn.Linear(5, 6)
    obs = torch.randn(7, 5)

    def grads_after(backward):
        net.zero_grad(set_to_none=True)
        out = net(obs)
        outputs = (out[:, :3], out[:, 3:].exp()) if gaussian else (out.log_softmax(-1),)
        loss = (out.tanh() * torch.linspace(-1, 1, 6)).sum() if with_loss else None
        roots = tuple(torch.randn(o.shape, generator=torch.Generator().manual_seed(i))
                      for i, o in enumerate(outputs))
        backward(loss, outputs, roots)
        return [p.grad.clone() for p in net.parameters()]

    def torchs(loss, outputs, roots):
        if loss is None:
            torch.autograd.backward(outputs, roots)
        else:
            torch.autograd.backward((loss, *outputs), (None, *roots))

    for got, want in zip(grads_after(backward_with_roots), grads_after(torchs)):
        assert torch.equal(got, want)


@pytest.mark.parametrize("gaussian", [False, True])
def test_transfer_gradients_from_roots_are_torchs_own_bit_for_bit(gaussian):
    # Under the relative scale ∇L_H comes from the engine straight, as torch.autograd.grad's.
    from a3c_ptf.transfer import transfer_gradients

    torch.manual_seed(4)
    net = torch.nn.Linear(5, 6)
    unused = torch.nn.Parameter(torch.ones(2))  # allow_unused: its gradient is None
    params = [*net.parameters(), unused]
    out = net(torch.randn(7, 5))
    outputs = (out[:, :3], out[:, 3:].exp()) if gaussian else (out.log_softmax(-1),)
    roots = tuple(torch.randn(o.shape, generator=torch.Generator().manual_seed(i))
                  for i, o in enumerate(outputs))
    got = transfer_gradients(params, outputs, "relative", roots)
    want = torch.autograd.grad(outputs, params, roots, retain_graph=True, allow_unused=True)
    assert got[-1] is None and want[-1] is None
    for g, w in zip(got[:-1], want[:-1]):
        assert torch.equal(g, w)
    assert all(p.grad is None for p in params)  # returned, not accumulated


def test_backward_with_roots_imports_no_sympy():
    # torch's check of a given root gradient imports sympy (≈ 0.6 s a PTF worker's start).
    code = ("import sys, torch\n"
            "from a3c_ptf.transfer import backward_with_roots\n"
            "x = torch.randn(3, 2, requires_grad=True); y = x * 2\n"
            "backward_with_roots(y.sum(), (y,), (torch.ones(3, 2),))\n"
            "assert torch.equal(x.grad, torch.full((3, 2), 4.0)), x.grad\n"
            "from a3c_ptf.transfer import transfer_gradients\n"
            "g, = transfer_gradients([x], (x * 3,), 'relative', (torch.ones(3, 2),))\n"
            "assert torch.equal(g, torch.full((3, 2), 3.0)), g\n"
            "print('sympy' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=Path(__file__).parent.parent)
    assert out.stdout.strip() == "False", out.stderr
