"""The option module (Eq. (3), Algorithm 2, Eq. (5), ε-greedy, masks), with hand-computed numbers.

Each equation's numbers hold for the numpy form the option learner runs (``a3c_ptf/option_steps``)
and for the torch oracle with autograd (``tests/oracles.py``).
"""
import copy

import numpy as np
import pytest
import torch

from a3c_ptf import option_steps
from a3c_ptf.call_and_return import SourceStack, applicability_mask
from a3c_ptf.networks import OptionNetwork
from a3c_ptf.option_steps import OptionSteps
from a3c_ptf.options import EpsilonSchedule
from a3c_ptf.rollout_kernel import epsilon_greedy, play_options
from tests.oracles import adaptive_xi, option_value_loss, option_value_upon_arrival, termination_loss


def test_upon_arrival_plain_and_double_max():
    q_target = torch.tensor([[1.0, 3.0]], requires_grad=True)
    beta = torch.tensor([[0.25, 0.5]], requires_grad=True)
    # plain: max Q′ = 3; U_0 = 0.75·1 + 0.25·3 = 1.5; U_1 = 0.5·3 + 0.5·3 = 3
    u = option_value_upon_arrival(q_target, beta)
    torch.testing.assert_close(u, torch.tensor([[1.5, 3.0]]))
    assert not u.requires_grad
    # double: argmax of the online Q = option 0 → max term Q′(s′, 0) = 1
    # U_0 = 0.75·1 + 0.25·1 = 1.0; U_1 = 0.5·3 + 0.5·1 = 2.0
    u2 = option_value_upon_arrival(q_target, beta, torch.tensor([[2.0, 0.0]]), double_max=True)
    torch.testing.assert_close(u2, torch.tensor([[1.0, 2.0]]))
    with pytest.raises(ValueError):
        option_value_upon_arrival(q_target, beta, double_max=True)
    q_np, beta_np = q_target.detach().numpy(), beta.detach().numpy()
    np.testing.assert_allclose(option_steps.option_value_upon_arrival(q_np, beta_np), [[1.5, 3.0]])
    np.testing.assert_allclose(option_steps.option_value_upon_arrival(
        q_np, beta_np, np.array([[2.0, 0.0]], np.float32), double_max=True), [[1.0, 2.0]])
    with pytest.raises(ValueError):
        option_steps.option_value_upon_arrival(q_np, beta_np, double_max=True)


def test_option_value_loss_by_hand_with_a_mask():
    q = torch.tensor([[1.0, 2.0], [0.5, 0.0]], requires_grad=True)
    rewards = torch.tensor([1.0, 0.0])
    terminated = torch.tensor([False, True])
    masks = torch.tensor([[1.0, 0.0], [1.0, 1.0]])
    upon_arrival = torch.tensor([[2.0, 4.0], [3.0, 3.0]])
    # y row 0 = 1 + 0.5·[2, 4] = [2, 3]; row 1 terminated: y = [0, 0]
    # masked squared errors: (2−1)² + (0−0.5)² + (0−0)² = 1.25 ((3−2)² is masked out); / B = 0.625
    loss = option_value_loss(q, rewards, terminated, masks, upon_arrival, gamma=0.5)
    torch.testing.assert_close(loss, torch.tensor(0.625))
    loss.backward()
    # ∂/∂Q = −2·m·(y − Q)/B: [[−1, 0], [0.5, 0]]
    torch.testing.assert_close(q.grad, torch.tensor([[-1.0, 0.0], [0.5, 0.0]]))
    y = option_steps.option_value_target(rewards.numpy(), terminated.float().numpy(),
                                         upon_arrival.numpy(), gamma=0.5)
    np.testing.assert_allclose(y, [[2.0, 3.0], [0.0, 0.0]])
    loss_np, d_q = option_steps.option_value_loss(q.detach().numpy(), y, masks.numpy())
    assert loss_np == pytest.approx(0.625)
    np.testing.assert_allclose(d_q, [[-1.0, 0.0], [0.5, 0.0]])


def test_masked_out_option_gets_no_gradient_in_the_network():
    torch.manual_seed(0)
    net = OptionNetwork(3, 2, hidden=(4, 4))
    q, _ = net(torch.randn(5, 3))
    masks = torch.tensor([[1.0, 0.0]]).expand(5, 2)
    loss = option_value_loss(q, torch.ones(5), torch.zeros(5), masks, torch.ones(5, 2), 0.9)
    loss.backward()
    assert float(net.q_head.weight.grad[1].abs().sum()) == 0.0
    assert float(net.q_head.bias.grad[1]) == 0.0
    assert float(net.q_head.bias.grad[0].abs()) > 0.0
    # The numpy backward of what the option learner runs: the same zero row.
    f = net.numpy_view()
    trace = f.trace(np.random.default_rng(0).random((5, 3), dtype=np.float32))
    q_np = f.outputs(trace[2])["q"]
    _, d_q = option_steps.option_value_loss(q_np, np.ones((5, 2), np.float32), masks.numpy())
    d_weight, d_bias = f.backward(*trace, "q", d_q)[-2:]
    assert float(np.abs(d_weight[1]).sum()) == 0.0 and float(d_bias[1]) == 0.0
    assert float(np.abs(d_bias[0])) > 0.0


def test_termination_loss_by_hand():
    q_next = torch.tensor([[1.0, 3.0], [2.0, 0.5]])
    beta = torch.tensor([0.4, 0.7], requires_grad=True)
    # A = [1 − 3, 2 − 2] = [−2, 0]; A + ξ = [−1.9, 0.1]; loss = (0.4·−1.9 + 0.7·0.1)/2 = −0.345
    loss = termination_loss(beta, q_next, torch.tensor([0, 0]), 0.1)
    torch.testing.assert_close(loss, torch.tensor(-0.345))
    loss.backward()
    torch.testing.assert_close(beta.grad, torch.tensor([-0.95, 0.05]))
    empty = termination_loss(torch.zeros(0, requires_grad=True), torch.zeros(0, 2), torch.zeros(0, dtype=torch.long), 0.1)
    assert float(empty.detach()) == 0.0
    # numpy: the same loss; its gradient is with respect to β's logit, ∂loss/∂β · β(1 − β)
    weight = option_steps.option_advantage(q_next.numpy(), np.array([0, 0])) + 0.1
    np.testing.assert_allclose(weight, [-1.9, 0.1], rtol=1e-6)
    loss_np, d_logit = option_steps.termination_loss(beta.detach().numpy(), weight)
    assert loss_np == pytest.approx(-0.345)
    np.testing.assert_allclose(d_logit, [-0.95 * 0.4 * 0.6, 0.05 * 0.7 * 0.3], rtol=1e-5)


def _beta_after_one_step(net: OptionNetwork, s_next: torch.Tensor, option: int, xi: float) -> tuple[float, float]:
    net = copy.deepcopy(net)
    q, beta = net(s_next)
    before = float(beta[0, option].detach())
    loss = termination_loss(beta[:, option], q.detach(), torch.tensor([option]), xi)
    opt = torch.optim.SGD(net.parameters(), lr=0.5)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return before, float(net(s_next)[1][0, option].detach())


def test_termination_step_lowers_beta_of_the_best_option_and_raises_the_worse():
    torch.manual_seed(0)
    net = OptionNetwork(3, 2, hidden=(8, 8))
    with torch.no_grad():  # Q(s′, ·) = [1, 0] everywhere: option 0 is best, option 1 worse by 1 > ξ
        net.q_head.weight.zero_()
        net.q_head.bias.copy_(torch.tensor([1.0, 0.0]))
    s_next = torch.tensor([[0.5, -0.2, 0.8]])
    before, after = _beta_after_one_step(net, s_next, option=0, xi=0.01)  # A = 0: step −α∂β·ξ
    assert after < before
    before, after = _beta_after_one_step(net, s_next, option=1, xi=0.01)  # A + ξ = −0.99 < 0
    assert after > before
    before, after = _beta_after_one_step(net, s_next, option=0, xi=0.0)  # A + ξ = 0: no step
    assert after == before
    # The numpy step the option learner runs (Adam) moves β the same ways.
    before, after = _numpy_beta_after_one_step(net, s_next, option=0, xi=0.01)
    assert after < before
    before, after = _numpy_beta_after_one_step(net, s_next, option=1, xi=0.01)
    assert after > before
    before, after = _numpy_beta_after_one_step(net, s_next, option=0, xi=0.0)
    assert after == before


def _numpy_beta_after_one_step(net: OptionNetwork, s_next: torch.Tensor, option: int,
                               xi: float) -> tuple[float, float]:
    net = copy.deepcopy(net)
    with torch.no_grad():
        before = float(net(s_next)[1][0, option])
        OptionSteps(net, copy.deepcopy(net), lr=0.01).termination_step(s_next.numpy(),
                                                                       np.array([option]), xi)
        return before, float(net(s_next)[1][0, option])


def test_adaptive_xi():
    q = torch.tensor([[1.0, 3.0, 2.0], [5.0, 5.0, 0.0]])
    torch.testing.assert_close(adaptive_xi(q), torch.tensor([0.8, 0.0]))  # 0.8·(3 − 2), 0.8·(5 − 5)
    torch.testing.assert_close(adaptive_xi(q, scale=0.5), torch.tensor([0.5, 0.0]))
    torch.testing.assert_close(adaptive_xi(torch.tensor([[4.0], [2.0]])), torch.tensor([0.0, 0.0]))
    np.testing.assert_allclose(option_steps.adaptive_xi(q.numpy()), [0.8, 0.0], rtol=1e-6)
    np.testing.assert_allclose(option_steps.adaptive_xi(q.numpy(), scale=0.5), [0.5, 0.0])
    np.testing.assert_array_equal(option_steps.adaptive_xi(np.array([[4.0], [2.0]])), [0.0, 0.0])
    assert option_steps.termination_xi(q.numpy(), None) == pytest.approx([0.8, 0.0])


def test_epsilon_schedule():
    eps = EpsilonSchedule()
    assert eps.value(0) == 1.0
    assert eps.value(500) == pytest.approx(0.5)
    assert eps.value(950) == pytest.approx(0.05)
    assert eps.value(5000) == 0.05
    assert EpsilonSchedule(0.5, 0.1, 0.01).value(10) == pytest.approx(0.4)


def test_epsilon_greedy():
    # (u_ε, u_o): explore iff u_ε < ε, then option ⌊u_o·n⌋; else the argmax, ties by u_o
    q = np.array([0.1, 0.9, 0.3], np.float32)
    assert [epsilon_greedy(q, 0.0, 0.0, u) for u in (0.0, 0.5, 0.999)] == [1, 1, 1]
    assert [epsilon_greedy(q, 0.5, 0.49, u) for u in (0.0, 0.34, 0.67, 0.999)] == [0, 1, 2, 2]
    assert epsilon_greedy(q, 0.5, 0.5, 0.0) == 1  # u_ε = ε: greedy
    ties = np.array([1.0, 0.0, 1.0, 1.0], np.float32)  # three maxima: 0, 2, 3
    assert [epsilon_greedy(ties, 0.0, 0.9, u) for u in (0.0, 0.34, 0.67, 0.999)] == [0, 2, 3, 3]
    rng = np.random.default_rng(0)  # drawn uniforms: each tied maximum ≈ 1000 of 3000 (sd ≈ 26)
    picks = np.bincount([epsilon_greedy(ties, 0.0, *rng.random(2)) for _ in range(3000)],
                        minlength=4)
    assert picks[1] == 0 and np.all(np.abs(picks[[0, 2, 3]] - 1000) < 100)


def test_call_and_return_ends_an_option_iff_its_draw_is_below_beta():
    # Q and β on s_0 … s_3; option 0 active; draws (u_β, u_ε, u_o) per step after which it may end
    q = np.array([[0, 0], [0, 1], [1, 0], [1, 0]], np.float32)
    beta = np.array([[0.5, 0.5], [0.3, 0.9], [0.2, 0.7], [0.6, 0.1]], np.float32)
    draws = np.array([[0.35, 0.9, 0.0],   # 0.35 < β(s_1, 0) = 0.3? no: option 0 stays
                      [0.1, 0.9, 0.0],    # 0.1 < 0.2: ends; greedy on Q(s_2) = [1, 0] → 0
                      [0.05, 0.1, 0.7]])  # 0.05 < 0.6: ends; u_ε 0.1 < ε 0.2 → ⌊0.7·2⌋ = 1
    counts = np.zeros(2, np.int64)
    options, active, last, switches = play_options(q, beta, draws, 0, 0.2, 3, counts)
    assert options.tolist() == [0, 0, 0] and last == 1 and switches == 1
    np.testing.assert_allclose(active, [0.5, 0.3, 0.2])  # β(s_t, o_t)
    assert counts.tolist() == [3, 0]
    # the episode ended at s_3: one draw fewer, and the option cannot end there
    options, _, last, switches = play_options(q, beta, draws[:2], 0, 0.2, 3, counts)
    assert last == 0 and switches == 0 and counts.tolist() == [6, 0]


def _mask(*args, **kw):
    return torch.from_numpy(applicability_mask(*args, **kw))


def test_applicability_mask_discrete():
    source_probs = torch.tensor([
        # row 0: a = 2, o = 1 → π_0 argmax 0 ✗, option 1 ✓, π_2 argmax 2 ✓
        [[0.6, 0.3, 0.1], [0.2, 0.7, 0.1], [0.1, 0.1, 0.8]],
        # row 1: a = 1, o = 2 → π_0 argmax 1 ✓, π_1 tie 0/1 → first (0) ✗, option 2 ✓
        [[0.1, 0.8, 0.1], [0.45, 0.45, 0.1], [0.9, 0.05, 0.05]],
    ])
    actions, options = torch.tensor([2, 1]), torch.tensor([1, 2])
    mask = _mask((source_probs,), actions, options, 1.0)
    torch.testing.assert_close(mask, torch.tensor([[0.0, 1.0, 1.0], [1.0, 0.0, 1.0]]))
    # --mask-active selected: the active option only where its source selects a (row 0's
    # option 1 does not; row 1's option 2 picks 0, not 1)
    selected = _mask((source_probs,), actions, options, 1.0, active=False)
    torch.testing.assert_close(selected, torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    # the stack's one-call path gives the same mask, and the active sources' rows
    _, same, (active,) = _Given((source_probs,)).targets(None, actions, options, 1.0)
    torch.testing.assert_close(torch.from_numpy(same), mask)
    torch.testing.assert_close(torch.from_numpy(active), source_probs[[0, 1], [1, 2]])


class _Given(SourceStack):
    """A stack that is not stacked (the fallback path) and returns fixed outputs."""

    def __init__(self, outputs):
        super().__init__([])
        self.outputs = outputs

    def __call__(self, obs):
        return self.outputs


def test_applicability_mask_continuous():
    actions = torch.tensor([[0.5, -0.2], [0.0, 0.0]])
    mean = torch.tensor([
        # row 0 (o = 2): |a − μ_0| = [0.1, 0.1] ≤ σ_0 ✓; |a − μ_1| = [0, 0.7] > 0.1 ✗; μ_2 far but active ✓
        [[0.4, -0.1], [0.5, 0.5], [-0.9, 0.9]],
        # row 1 (o = 0): μ_1 within [0.1, 0.1] ✓; μ_2: |0 − 0.3| > 0.2 ✗
        [[0.9, 0.9], [0.05, -0.05], [0.0, 0.3]],
    ])
    std = torch.tensor([
        [[0.2, 0.2], [0.1, 0.1], [0.1, 0.1]],
        [[0.1, 0.1], [0.1, 0.1], [1.0, 0.2]],
    ])
    options = torch.tensor([2, 0])
    mask = _mask((mean, std), actions, options, 1.0)
    torch.testing.assert_close(mask, torch.tensor([[1.0, 0.0, 1.0], [1.0, 1.0, 0.0]]))
    # k = 0.4: row 0's π_0 needs 0.1 ≤ 0.08 ✗; row 1's π_1 needs 0.05 ≤ 0.04 ✗
    mask_k = _mask((mean, std), actions, options, 0.4)
    torch.testing.assert_close(mask_k, torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]))
    # --mask-active selected: row 0's active μ_2 is far from a, row 1's μ_0 too
    selected = _mask((mean, std), actions, options, 1.0, active=False)
    torch.testing.assert_close(selected, torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]))
    # --self-option: o = 3 is π itself; no source column is marked for it, its own is all ones
    with_self = _mask((mean, std), actions, torch.tensor([3, 0]), 1.0, self_option=True)
    torch.testing.assert_close(with_self, torch.tensor([[1.0, 0.0, 0.0, 1.0],
                                                        [1.0, 1.0, 0.0, 1.0]]))
    # the one-call path: the same mask; the active sources' rows, π's step (o = 3) as source 2's
    _, same, (mu, sigma) = _Given((mean, std)).targets(None, actions, torch.tensor([3, 0]), 1.0,
                                                       self_option=True)
    torch.testing.assert_close(torch.from_numpy(same), with_self)
    torch.testing.assert_close(torch.from_numpy(mu), mean[[0, 1], [2, 0]])
    torch.testing.assert_close(torch.from_numpy(sigma), std[[0, 1], [2, 0]])


def test_relative_xi_is_a_thousandth_of_the_mean_absolute_option_value():
    from tests.oracles import relative_xi

    q = torch.tensor([[1.0, -3.0, 2.0], [1e-4, 1e-4, -1e-4]])
    torch.testing.assert_close(relative_xi(q), torch.tensor([0.002, 1e-7]))
    np.testing.assert_allclose(option_steps.relative_xi(q.numpy()), [0.002, 1e-7], rtol=1e-5)
    np.testing.assert_allclose(option_steps.termination_xi(q.numpy(), "relative"), [0.002, 1e-7],
                               rtol=1e-5)
    assert option_steps.termination_xi(q.numpy(), 0.25) == 0.25


def test_spread_xi_is_half_the_range_of_the_option_values():
    # rows: range 2 − (−3) = 5 → 2.5; all equal → 0
    q = np.array([[1.0, -3.0, 2.0], [0.4, 0.4, 0.4]], np.float32)
    np.testing.assert_allclose(option_steps.termination_xi(q, "spread"), [2.5, 0.0])
    # Eq. (5)'s weight A + ξ: the options above the middle of the range keep running (> 0
    # lowers β), the one below it terminates sooner
    rows = np.zeros(3, np.int64)
    weight = (option_steps.option_advantage(q[rows], np.arange(3))
              + option_steps.termination_xi(q[rows], "spread"))
    np.testing.assert_allclose(weight, [1.5, -2.5, 2.5])
