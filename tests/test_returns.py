"""n-step returns (Alg. 1 l. 14–16) and GAE, with termination vs truncation, by hand."""
import torch

from a3c_ptf.returns import gae, n_step_returns


def test_n_step_returns_bootstrapped():
    # R_2 = 2 + 0.9·10 = 11; R_1 = 0 + 0.9·11 = 9.9; R_0 = 1 + 0.9·9.9 = 9.91
    out = n_step_returns(torch.tensor([1.0, 0.0, 2.0]), 10.0, 0.9)
    torch.testing.assert_close(out, torch.tensor([9.91, 9.9, 11.0]))
    assert out.dtype == torch.float32


def test_n_step_returns_terminated_and_tensor_bootstrap():
    # R_2 = 2; R_1 = 1.8; R_0 = 1 + 1.62 = 2.62
    torch.testing.assert_close(n_step_returns(torch.tensor([1.0, 0.0, 2.0]), 0.0, 0.9), torch.tensor([2.62, 1.8, 2.0]))
    v = torch.tensor(10.0, requires_grad=True)
    out = n_step_returns(torch.tensor([1.0, 0.0, 2.0]), v, 0.9)
    torch.testing.assert_close(out, torch.tensor([9.91, 9.9, 11.0]))
    assert not out.requires_grad


REWARDS = torch.tensor([1.0, 0.0, 2.0])
VALUES = torch.tensor([0.5, 1.0, 1.5])
# next_values[1] = V(real final obs of the episode that ended at t = 1) = 4.0, not VALUES[2].
NEXT_VALUES = torch.tensor([1.0, 4.0, 3.0])


def test_gae_truncation_in_the_middle_bootstraps():
    # γ = 0.9, λ = 0.5, γλ = 0.45; truncated at t = 1.
    # δ_2 = 2 + 0.9·3 − 1.5 = 3.2;  A_2 = 3.2
    # δ_1 = 0 + 0.9·4 − 1.0 = 2.6;  A_1 = 2.6 (trace cut)
    # δ_0 = 1 + 0.9·1 − 0.5 = 1.4;  A_0 = 1.4 + 0.45·2.6 = 2.57
    adv, ret = gae(REWARDS, VALUES, NEXT_VALUES, torch.tensor([False, False, False]),
                   torch.tensor([False, True, False]), 0.9, 0.5)
    torch.testing.assert_close(adv, torch.tensor([2.57, 2.6, 3.2]))
    torch.testing.assert_close(ret, torch.tensor([3.07, 3.6, 4.7]))


def test_gae_termination_in_the_middle_does_not_bootstrap():
    # δ_1 = 0 − 1.0 = −1.0; A_1 = −1.0; A_0 = 1.4 + 0.45·(−1.0) = 0.95
    adv, ret = gae(REWARDS, VALUES, NEXT_VALUES, torch.tensor([False, True, False]),
                   torch.tensor([False, True, False]), 0.9, 0.5)
    torch.testing.assert_close(adv, torch.tensor([0.95, -1.0, 3.2]))
    torch.testing.assert_close(ret, torch.tensor([1.45, 0.0, 4.7]))


def test_gae_with_lambda_one_equals_n_step_returns():
    values = torch.tensor([0.5, 1.0, 1.5], requires_grad=True)
    next_values = torch.tensor([1.0, 1.5, 10.0])  # V(s_{t+1}) chained, V(s_3) = 10
    no = torch.zeros(3, dtype=torch.bool)
    adv, ret = gae(REWARDS, values, next_values, no, no, 0.9, 1.0)
    torch.testing.assert_close(ret, torch.tensor([9.91, 9.9, 11.0]))
    assert not adv.requires_grad and not ret.requires_grad
