"""The A3C loss (Alg. 1 l. 17–18) on a two-step rollout, values and gradients by hand; global-norm clipping."""
import math

import torch

from a3c_ptf.a3c import a3c_loss, clip_grad_norm


def test_a3c_loss_values_and_gradients():
    log_probs = torch.tensor([math.log(0.5), math.log(0.25)], requires_grad=True)
    entropies = torch.tensor([1.0, 0.5], requires_grad=True)
    values = torch.tensor([1.0, 2.0], requires_grad=True)
    returns = torch.tensor([3.0, 1.0])
    policy_loss, value_loss, entropy = a3c_loss(log_probs, entropies, values, returns, entropy_coef=0.1)
    # A = R − V = [2, −1]; −log π·A = [0.693147·2, −1.386294·1] = [1.386294, −1.386294] → mean 0
    # policy_loss = 0 − 0.1·mean([1, 0.5]) = −0.075
    torch.testing.assert_close(policy_loss, torch.tensor(-0.075))
    # value_loss = mean([2², 1²]) = 2.5
    torch.testing.assert_close(value_loss, torch.tensor(2.5))
    torch.testing.assert_close(entropy, torch.tensor(0.75))
    assert not entropy.requires_grad

    (policy_loss + value_loss).backward()
    # ∂/∂log π = −A/T = [−1, 0.5];  ∂/∂H = −ρ/T = −0.05;  ∂/∂V = −2(R − V)/T = [−2, 1] (policy term detached)
    torch.testing.assert_close(log_probs.grad, torch.tensor([-1.0, 0.5]))
    torch.testing.assert_close(entropies.grad, torch.tensor([-0.05, -0.05]))
    torch.testing.assert_close(values.grad, torch.tensor([-2.0, 1.0]))


def test_clip_grad_norm_is_global_and_returns_the_pre_clip_norm():
    a = torch.nn.Parameter(torch.zeros(1))
    b = torch.nn.Parameter(torch.zeros(1))
    a.grad, b.grad = torch.tensor([3.0]), torch.tensor([4.0])
    assert clip_grad_norm([a, b], 10.0) == 5.0  # √(9 + 16); below 10: unchanged
    torch.testing.assert_close(a.grad, torch.tensor([3.0]))
    assert math.isclose(clip_grad_norm([a, b], 1.0), 5.0)
    # scaled by 1/5 (up to clip_grad_norm_'s 1e-6 in the denominator)
    torch.testing.assert_close(a.grad, torch.tensor([0.6]))
    torch.testing.assert_close(b.grad, torch.tensor([0.8]))
