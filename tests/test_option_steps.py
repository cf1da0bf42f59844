"""The numpy option steps (Algorithm 2, Eq. (5), Adam) against the torch oracle and torch's Adam."""
import copy

import numpy as np
import pytest
import torch

from a3c_ptf.networks import OptionNetwork
from a3c_ptf.option_steps import OptionSteps
from tests.oracles import (adaptive_xi, option_value_loss, option_value_upon_arrival, relative_xi,
                           termination_loss)

OBS, N, B = 53, 4, 32


def _torch_value_step(net, target, opt, b, gamma, double_max):
    """The reference: the torch oracle with autograd and torch's Adam."""
    q_both, beta_both = net(torch.cat([b["obs"], b["next_obs"]]))
    q, q_next, beta_next = q_both[:B], q_both[B:].detach(), beta_both[B:].detach()
    with torch.no_grad():
        u = option_value_upon_arrival(target(b["next_obs"])[0], beta_next, q_next, double_max)
    loss = option_value_loss(q, b["rewards"], b["terminated"], b["masks"], u, gamma)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(loss.detach())


def _torch_termination_step(net, opt, next_obs, options, xi):
    q_next, beta_next = net(next_obs)
    q_next = q_next.detach()
    xi = adaptive_xi(q_next) if xi is None else relative_xi(q_next) if xi == "relative" else xi
    loss = termination_loss(beta_next.gather(1, options.unsqueeze(1)).squeeze(1), q_next, options, xi)
    opt.zero_grad()
    loss.backward()
    opt.step()
    return float(loss.detach())


def _batch(rng, obs=OBS, n=N):
    return {"obs": rng.random((B, obs), dtype=np.float32),
            "next_obs": rng.random((B, obs), dtype=np.float32),
            "rewards": rng.random(B, dtype=np.float32),
            "terminated": (rng.random(B) < 0.2).astype(np.float32),
            "masks": (rng.random((B, n)) < 0.5).astype(np.float32)}


@pytest.mark.parametrize("activation,double_max,xi,authors",
                         [("relu", False, 0.001, False), ("relu", True, None, False),
                          ("tanh", False, None, False), ("relu6", True, 0.5, False),
                          ("relu6", True, None, True), ("relu", False, "relative", False)])
def test_numpy_steps_give_what_autograd_and_torch_adam_give(activation, double_max, xi, authors):
    """``authors``: the Q head through tanh, and one Adam for Q, another for β (shared trunk)."""
    torch.manual_seed(0)
    ref = OptionNetwork(OBS, N, activation=activation, q_tanh=authors)
    with torch.no_grad():
        for p in ref.parameters():  # larger weights: more units active, relu6 saturating
            p.mul_(3.0)
    ref_target = copy.deepcopy(ref)
    with torch.no_grad():
        for p in ref_target.parameters():
            p.add_(0.1 * torch.randn_like(p))  # a target that differs from the online net
    net, target = copy.deepcopy(ref), copy.deepcopy(ref_target)
    opt = q_opt = torch.optim.Adam(ref.parameters(), lr=1e-3)
    if authors:
        trunk = list(ref.trunk.parameters())
        q_opt = torch.optim.Adam(list(ref.q_head.parameters()) + trunk, lr=1e-3)
        opt = torch.optim.Adam(trunk + list(ref.beta_head.parameters()), lr=1e-3)
    steps = OptionSteps(net, target, lr=1e-3, separate_optimizers=authors)
    rng = np.random.default_rng(1)
    for i in range(12):
        if i % 3 == 2:
            next_obs = rng.random((20, OBS), dtype=np.float32)
            options = rng.integers(0, N, 20)
            want = _torch_termination_step(ref, opt, torch.as_tensor(next_obs),
                                           torch.as_tensor(options), xi)
            got = steps.termination_step(next_obs, options, xi)
        else:
            b = _batch(rng)
            want = _torch_value_step(ref, ref_target, q_opt, {k: torch.as_tensor(v) for k, v in b.items()},
                                     0.99, double_max)
            got = steps.value_step(b["obs"], b["rewards"], b["next_obs"], b["terminated"],
                                   b["masks"], 0.99, double_max)
        assert got == pytest.approx(want, rel=1e-4, abs=1e-6)
        for p, r in zip(net.parameters(), ref.parameters()):
            torch.testing.assert_close(p, r, rtol=1e-4, atol=1e-6)
    assert any(not torch.equal(p, q) for p, q in zip(net.parameters(), target.parameters()))


def test_a_value_step_leaves_the_termination_head_alone_and_vice_versa():
    torch.manual_seed(1)
    net = OptionNetwork(OBS, N)
    steps = OptionSteps(net, copy.deepcopy(net), lr=1e-2)
    b = _batch(np.random.default_rng(2))
    beta_before = net.beta_head.weight.detach().clone()
    steps.value_step(b["obs"], b["rewards"], b["next_obs"], b["terminated"], b["masks"], 0.99)
    assert torch.equal(net.beta_head.weight, beta_before)
    q_before = net.q_head.weight.detach().clone()
    steps.termination_step(b["next_obs"], np.zeros(B, np.int64), 0.001)
    assert torch.equal(net.q_head.weight, q_before)
    assert not torch.equal(net.beta_head.weight, beta_before)


def test_the_option_learner_microbenchmark_runs_and_times_every_line():
    """benchmarks/option_learner.py on a few calls: every measured thing gets a positive time."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "option_learner.py"
    spec = importlib.util.spec_from_file_location("option_learner_bench", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    lines = bench.measure("pinball-gprime", updates=3, repeats=1, fill=1000)
    assert [what for what, _ in lines][:3] == ["value_step (batch 32), compiled",
                                                "sample + value_step", "value_step (batch 32), numpy"]
    assert len(lines) == 7 and all(cpu >= 0 and wall > 0 for _, (cpu, wall) in lines)
