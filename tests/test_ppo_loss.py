"""PPO-clip loss (Schulman et al. 2017) against hand numbers: clipping, gradients, approx_kl, clipfrac."""
import math

import torch

from a3c_ptf.ppo import minibatches, ppo_loss


def test_ppo_loss_by_hand():
    old = torch.zeros(3)
    new = torch.tensor([math.log(1.5), math.log(0.5), 0.0], requires_grad=True)  # r = [1.5, 0.5, 1]
    adv = torch.tensor([1.0, -1.0, 2.0])
    policy_loss, entropy, approx_kl, clipfrac = ppo_loss(
        new, old, adv, torch.ones(3), clip=0.2, entropy_coef=0.01, normalize_advantages=False)
    # r·A = [1.5, −0.5, 2]; clip(r)·A = [1.2, −0.8, 2]; min = [1.2, −0.8, 2] → mean 0.8
    torch.testing.assert_close(policy_loss, torch.tensor(-0.8 - 0.01))
    torch.testing.assert_close(entropy, torch.tensor(1.0))
    # (r − 1) − ln r = [0.5 − 0.405465, −0.5 + 0.693147, 0] = [0.094535, 0.193147, 0] → mean 0.095894
    torch.testing.assert_close(approx_kl, torch.tensor(0.095894), atol=1e-6, rtol=0)
    torch.testing.assert_close(clipfrac, torch.tensor(2 / 3))
    policy_loss.backward()
    # samples 0 and 1 are on the clipped branch (no gradient); sample 2: −r·A/3 = −2/3
    torch.testing.assert_close(new.grad, torch.tensor([0.0, 0.0, -2 / 3]))


def test_ratio_one_gives_zero_kl_and_clipfrac_and_normalised_advantages():
    logp = torch.tensor([-1.0, -2.0, -0.5])
    # A = [1, 2, 3] → mean 2, unbiased std 1 → [−1, 0, 1]; −mean(r·A) = 0; − 0.005·mean(H)
    policy_loss, _, approx_kl, clipfrac = ppo_loss(
        logp, logp, torch.tensor([1.0, 2.0, 3.0]), torch.tensor([2.0, 2.0, 2.0]), 0.2, 0.005)
    torch.testing.assert_close(policy_loss, torch.tensor(-0.01))
    assert float(approx_kl) == 0.0 and float(clipfrac) == 0.0


def test_minibatches_cover_every_index_once():
    batches = list(minibatches(10, 4, torch.Generator().manual_seed(0)))
    assert [len(b) for b in batches] == [4, 4, 2]
    assert sorted(torch.cat(batches).tolist()) == list(range(10))
