"""Actor, Critic, OptionNetwork (paper appendix): shapes, heads, and hand-set weights with hand-computed outputs."""
import math

import numpy as np
import pytest
import torch
from gymnasium.spaces import Box, Discrete

from a3c_ptf.networks import ACTIVATIONS, Actor, Critic, OptionNetwork, mlp


def _set_linear(layer: torch.nn.Linear, weight, bias) -> None:
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(weight, dtype=torch.float32))
        layer.bias.copy_(torch.tensor(bias, dtype=torch.float32))


def _hand_discrete_actor() -> Actor:
    # One hidden unit per input (identity), identity logits: logits = relu(obs).
    actor = Actor(2, Discrete(2), hidden=(2,))
    _set_linear(actor.trunk[0], [[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0])
    _set_linear(actor.logits_head, [[1.0, 0.0], [0.0, 1.0]], [0.0, 0.0])
    return actor


def _hand_gaussian_actor(std_bias: float = 0.0) -> Actor:
    # mean = tanh(relu(x)), std = softplus(std_bias) + 1e-5 whatever the input.
    actor = Actor(1, Box(-1.0, 1.0, (1,), np.float32), hidden=(1,))
    _set_linear(actor.trunk[0], [[1.0]], [0.0])
    _set_linear(actor.mean_head, [[1.0]], [0.0])
    _set_linear(actor.std_head, [[0.0]], [std_bias])
    return actor


def test_mlp_layers_and_parameter_count():
    net = mlp(3, (4, 5), 2)
    kinds = [type(m).__name__ for m in net]
    assert kinds == ["Linear", "ReLU", "Linear", "ReLU", "Linear"]
    # 3·4 + 4 + 4·5 + 5 + 5·2 + 2 = 16 + 25 + 12 = 53
    assert sum(p.numel() for p in net.parameters()) == 53
    assert isinstance(mlp(3, (4,), 1, activation="relu6")[1], torch.nn.ReLU6)
    assert set(ACTIVATIONS) == {"relu", "relu6", "tanh"}


def test_each_activation_is_the_same_function_in_torch_and_numpy_with_its_derivative():
    from a3c_ptf.config import ACTIVATIONS as CLI_ACTIVATIONS

    assert CLI_ACTIVATIONS == tuple(ACTIVATIONS)  # what --activation offers is what is built
    z = torch.linspace(-8.0, 8.0, 161, requires_grad=True)  # both sides of relu6's 6
    for name, act in ACTIVATIONS.items():
        h = act.module()(z)
        (dh,) = torch.autograd.grad(h.sum(), z)
        torch.testing.assert_close(act.torch(z), h)
        zn, hn = z.detach().numpy(), h.detach().numpy()
        np.testing.assert_allclose(act.numpy(zn), hn, rtol=1e-6, atol=1e-7, err_msg=name)
        np.testing.assert_allclose(act.derivative(zn, hn), dh.numpy(), rtol=1e-5, atol=1e-6,
                                   err_msg=name)


def test_unknown_activation_names_the_allowed_ones():
    with pytest.raises(ValueError, match="relu6"):
        mlp(3, (4,), 2, activation="gelu")


def test_unsupported_action_space():
    with pytest.raises(ValueError, match="Discrete"):
        Actor(3, Box(-1.0, 1.0, (2, 2), np.float32))


def test_discrete_actor_hand_weights():
    actor = _hand_discrete_actor()
    obs = torch.tensor([[math.log(3.0), 0.0]])
    # softmax([ln 3, 0]) = [3/4, 1/4]
    (probs,) = actor.dist_params(obs)
    torch.testing.assert_close(probs, torch.tensor([[0.75, 0.25]]))
    dist = actor(obs)
    torch.testing.assert_close(actor.log_prob(dist, torch.tensor([0])), torch.tensor([math.log(0.75)]))
    # H = −(0.75 ln 0.75 + 0.25 ln 0.25) = 0.215762 + 0.346574 = 0.562335
    torch.testing.assert_close(actor.entropy(dist), torch.tensor([0.562335]), atol=1e-6, rtol=0)
    assert actor.greedy(np.array([math.log(3.0), 0.0], np.float32)) == 0


def test_discrete_act_is_an_int_and_samples_the_policy():
    actor = _hand_discrete_actor()
    obs = np.array([math.log(3.0), 0.0], np.float32)
    g = torch.Generator().manual_seed(0)
    draws = [actor.act(obs, g) for _ in range(4000)]
    assert all(type(a) is int for a in draws)
    # P(a = 0) = 0.75; binomial sd = sqrt(0.75·0.25/4000) ≈ 0.007
    assert abs(draws.count(0) / 4000 - 0.75) < 0.03


def test_act_is_reproducible_with_a_seeded_generator():
    torch.manual_seed(1)
    actor = Actor(53, Discrete(4))
    cont = Actor(4, Box(-1.0, 1.0, (2,), np.float32))
    obs = np.zeros(53, np.float32)
    obs[[3, 30]] = 1.0
    obs4 = np.array([0.1, 0.2, 0.0, -0.3], np.float32)
    runs = []
    for _ in range(2):
        g = torch.Generator().manual_seed(123)
        runs.append(([actor.act(obs, g) for _ in range(20)], [cont.act(obs4, g) for _ in range(5)]))
    assert runs[0][0] == runs[1][0]
    assert all(np.array_equal(a, b) for a, b in zip(runs[0][1], runs[1][1]))
    assert all(0 <= a < 4 for a in runs[0][0])


def test_gaussian_actor_hand_weights():
    actor = _hand_gaussian_actor()
    obs = torch.tensor([[0.5]])
    mean, std = actor.dist_params(obs)
    std_expected = math.log(2.0) + 1e-5  # softplus(0) + 1e-5
    torch.testing.assert_close(mean, torch.tensor([[math.tanh(0.5)]]))  # 0.462117
    torch.testing.assert_close(std, torch.tensor([[std_expected]]))
    dist = actor(obs)
    # log N(μ; μ, σ) = −ln σ − ½ ln 2π = 0.366492 − 0.918939 = −0.552446
    lp = actor.log_prob(dist, mean)
    torch.testing.assert_close(lp, torch.tensor([-math.log(std_expected) - 0.5 * math.log(2 * math.pi)]))
    # entropy = ½ ln(2πe σ²) = 1.418939 − 0.366492 = 1.052447
    torch.testing.assert_close(actor.entropy(dist), torch.tensor([0.5 * math.log(2 * math.pi * math.e * std_expected**2)]))
    np.testing.assert_allclose(actor.greedy(np.array([0.5], np.float32)), [math.tanh(0.5)], rtol=1e-6)


def test_gaussian_log_prob_and_entropy_sum_over_dimensions():
    torch.manual_seed(0)
    actor = Actor(4, Box(-1.0, 1.0, (2,), np.float32))
    obs = torch.randn(5, 4)
    dist = actor(obs)
    actions = torch.randn(5, 2)
    torch.testing.assert_close(actor.log_prob(dist, actions), dist.log_prob(actions)[:, 0] + dist.log_prob(actions)[:, 1])
    assert actor.entropy(dist).shape == (5,)


def test_gaussian_act_is_unclipped_float32():
    # std = softplus(3) ≈ 3.049: many samples fall outside [−1, 1] and must come back unclipped.
    actor = _hand_gaussian_actor(std_bias=3.0)
    g = torch.Generator().manual_seed(0)
    samples = np.stack([actor.act(np.array([0.5], np.float32), g) for _ in range(2000)])
    assert samples.dtype == np.float32 and samples.shape == (2000, 1)
    assert np.abs(samples).max() > 2.0
    # sample mean ≈ tanh(0.5) = 0.4621 (sd of the mean 3.05/√2000 ≈ 0.07), sample std ≈ 3.049
    assert abs(samples.mean() - math.tanh(0.5)) < 0.25
    assert abs(samples.std() - (math.log1p(math.exp(3.0)) + 1e-5)) < 0.15


def test_default_shapes_and_ranges():
    torch.manual_seed(0)
    disc = Actor(53, Discrete(4))
    assert disc.discrete and disc.action_dim == 4
    obs = torch.rand(32, 53)
    dist = disc(obs)
    assert dist.logits.shape == (32, 4)
    (probs,) = disc.dist_params(obs)
    torch.testing.assert_close(probs.sum(-1), torch.ones(32))
    assert disc.log_prob(dist, torch.zeros(32, dtype=torch.long)).shape == (32,)
    assert disc.entropy(dist).shape == (32,)

    cont = Actor(4, Box(-1.0, 1.0, (2,), np.float32))
    assert not cont.discrete and cont.action_dim == 2
    big = 1000.0 * torch.randn(16, 4)  # saturate the heads
    mean, std = cont.dist_params(big)
    assert mean.shape == std.shape == (16, 2)
    assert bool((mean.abs() <= 1.0).all()) and bool((std >= 1e-5).all())
    assert cont.act(np.zeros(4, np.float32)).shape == (2,)

    critic = Critic(53)
    assert critic(obs).shape == (32,)


def test_critic_hand_weights():
    critic = Critic(1, hidden=(1,))
    _set_linear(critic.net[0], [[2.0]], [0.0])
    _set_linear(critic.net[2], [[3.0]], [1.0])
    # V = 3·relu(2x) + 1: x = 0.5 → 4, x = −1 → 1
    torch.testing.assert_close(critic(torch.tensor([[0.5], [-1.0]])), torch.tensor([4.0, 1.0]))


def test_option_network_heads():
    torch.manual_seed(0)
    net = OptionNetwork(53, 4)
    q, beta = net(torch.rand(7, 53))
    assert q.shape == beta.shape == (7, 4)
    assert bool(((beta > 0) & (beta < 1)).all())
    # zero termination head → β = sigmoid(0) = 0.5; q head bias only → q = bias
    with torch.no_grad():
        net.beta_head.weight.zero_()
        net.beta_head.bias.zero_()
        net.q_head.weight.zero_()
        net.q_head.bias.copy_(torch.tensor([1.0, -2.0, 0.5, 0.0]))
    q, beta = net(torch.rand(3, 53))
    torch.testing.assert_close(beta, torch.full((3, 4), 0.5))
    torch.testing.assert_close(q, torch.tensor([[1.0, -2.0, 0.5, 0.0]]).expand(3, 4))


def test_actor_survives_pickling_and_deepcopy():
    # Workers receive the actor through a pickler; act()'s layer list must follow the copy.
    import copy
    import pickle

    actor = _hand_discrete_actor()
    for clone in (pickle.loads(pickle.dumps(actor)), copy.deepcopy(actor)):
        assert clone._linears[0] is clone.trunk[0]
        with torch.no_grad():
            clone.logits_head.bias.copy_(torch.tensor([-100.0, 0.0]))  # now action 1 always
        assert clone.act(np.array([math.log(3.0), 0.0], np.float32)) == 1
    assert actor.greedy(np.array([math.log(3.0), 0.0], np.float32)) == 0


# --- the numpy fast path of the rollout loop ------------------------------------------------

def test_numpy_sampler_draws_from_the_same_categorical_as_forward():
    import gymnasium as gym
    torch.manual_seed(0)
    actor = Actor(6, gym.spaces.Discrete(4))
    obs = np.linspace(-1, 1, 6).astype(np.float32)
    probs = actor(torch.as_tensor(obs).unsqueeze(0)).probs[0].detach().numpy()
    sample, rng = actor.numpy_sampler(), np.random.default_rng(1)
    counts = np.bincount([sample(obs, rng) for _ in range(20000)], minlength=4) / 20000
    np.testing.assert_allclose(counts, probs, atol=0.012)


def test_numpy_sampler_gaussian_moments_and_live_parameters():
    import gymnasium as gym
    torch.manual_seed(0)
    actor = Actor(4, gym.spaces.Box(-1, 1, (2,), np.float32))
    obs = np.array([0.3, -0.2, 0.5, 0.1], np.float32)
    dist = actor(torch.as_tensor(obs).unsqueeze(0))
    sample, rng = actor.numpy_sampler(), np.random.default_rng(2)
    draws = np.stack([sample(obs, rng) for _ in range(20000)])
    assert draws.dtype == np.float32 and draws.shape == (20000, 2)
    np.testing.assert_allclose(draws.mean(0), dist.mean[0].detach().numpy(), atol=0.02)
    np.testing.assert_allclose(draws.std(0), dist.stddev[0].detach().numpy(), rtol=0.03)
    # An in-place parameter update (as copy_parameters_ does) is seen without rebuilding.
    with torch.no_grad():
        actor.mean_head.bias.copy_(torch.tensor([50.0, -50.0]))
        actor.std_head.bias.fill_(-50.0)
    np.testing.assert_allclose(sample(obs, rng), [1.0, -1.0], atol=1e-3)


def test_option_numpy_forward_equals_torch_forward():
    torch.manual_seed(3)
    net = OptionNetwork(5, 3, activation="relu6")
    obs = np.array([0.5, -1.0, 2.0, 0.0, 1.5], np.float32)
    q, beta = net.numpy_forward()(obs)
    tq, tbeta = net(torch.as_tensor(obs).unsqueeze(0))
    np.testing.assert_allclose(q, tq[0].detach().numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(beta, tbeta[0].detach().numpy(), rtol=1e-5, atol=1e-6)


def test_the_std_bound_is_smooth_and_holds_in_torch_numpy_and_the_source_stack(tmp_path):
    """--std-max M: σ = s·M/(s + M) on the softplus s, the same in forward, act and the numpy
    sampler; never above M; a source file keeps its bound and the stacked sources apply it."""
    from a3c_ptf.call_and_return import SourceStack
    from a3c_ptf.sources import load_source, save_source
    from envs.tasks import make_task

    torch.manual_seed(4)
    box = Box(-1, 1, (2,), np.float32)
    free, bounded = Actor(4, box), Actor(4, box, std_max=1.0)
    bounded.load_state_dict(free.state_dict())
    obs = torch.tensor([[0.3, -0.2, 0.5, 0.1], [1.0, 2.0, -1.0, 0.0]])
    s = free(obs).stddev.detach()
    np.testing.assert_allclose(bounded(obs).stddev.detach(), s / (s + 1.0), rtol=1e-6)
    with torch.no_grad():
        free.std_head.bias.fill_(500.0)
        bounded.std_head.bias.fill_(500.0)
    assert free(obs).stddev.min() > 400 and 0.99 < float(bounded(obs).stddev.detach().max()) <= 1.0
    # The gradient still reaches the head where σ is at its bound (smooth, not a clamp).
    bounded.zero_grad()
    bounded(obs).stddev.sum().backward()
    assert float(bounded.std_head.bias.grad.abs().min()) > 0
    sample, rng = bounded.numpy_sampler(), np.random.default_rng(5)
    draws = np.stack([sample(obs[0].numpy(), rng) for _ in range(20000)])
    np.testing.assert_allclose(draws.std(0), bounded(obs[:1]).stddev[0].detach(), rtol=0.03)
    gen = torch.Generator().manual_seed(6)
    acts = np.stack([bounded.act(obs[0].numpy(), gen) for _ in range(5000)])
    np.testing.assert_allclose(acts.std(0), bounded(obs[:1]).stddev[0].detach(), rtol=0.05)

    env = make_task("pinball-g")
    paths = []
    for i in range(2):
        torch.manual_seed(10 + i)
        paths.append(save_source(tmp_path / f"s{i}.pt", Actor(4, env.action_space, std_max=0.5),
                                 env.observation_space, env.action_space, task="pinball-G1",
                                 hidden=64, activation="relu"))
    sources = [load_source(p, env) for p in paths]
    assert [s.actor.std_max for s in sources] == [0.5, 0.5]
    stack = SourceStack(sources)
    assert stack.stacked
    _, std = stack(obs)
    for i, src in enumerate(sources):
        np.testing.assert_allclose(std[:, i], src.actor(obs).stddev, rtol=1e-5)
    assert float(std.max()) < 0.5


def test_the_std_floor_holds_in_torch_numpy_and_the_source_stack(tmp_path):
    """--std-min F: σ = softplus + F in forward, act and the numpy sampler (so never below F,
    and the softplus's gradient unchanged); a source file keeps its floor and the stacked
    sources apply it."""
    from a3c_ptf.call_and_return import SourceStack
    from a3c_ptf.networks import numpy_std
    from a3c_ptf.sources import SourcePolicy, load_source, save_source
    from envs.tasks import make_task

    torch.manual_seed(7)
    box = Box(-1, 1, (2,), np.float32)
    free, floored = Actor(4, box), Actor(4, box, std_min=0.1)
    floored.load_state_dict(free.state_dict())
    obs = torch.tensor([[0.3, -0.2, 0.5, 0.1], [1.0, 2.0, -1.0, 0.0]])
    s = free(obs).stddev.detach()
    np.testing.assert_allclose(floored(obs).stddev.detach(), s - 1e-5 + 0.1, rtol=1e-6)
    with torch.no_grad():
        free.std_head.bias.fill_(-50.0)
        floored.std_head.bias.fill_(-50.0)
    assert float(free(obs).stddev.detach().max()) < 1e-4
    np.testing.assert_allclose(floored(obs).stddev.detach(), 0.1, rtol=1e-5)
    z = np.array([-50.0, 0.0, 3.0])
    np.testing.assert_allclose(numpy_std(z, std_min=0.1), np.logaddexp(0, z) + 0.1, rtol=1e-6)
    sample, rng = floored.numpy_sampler(), np.random.default_rng(8)
    draws = np.stack([sample(obs[0].numpy(), rng) for _ in range(20000)])
    np.testing.assert_allclose(draws.std(0), 0.1, rtol=0.03)
    gen = torch.Generator().manual_seed(9)
    acts = np.stack([floored.act(obs[0].numpy(), gen) for _ in range(5000)])
    np.testing.assert_allclose(acts.std(0), 0.1, rtol=0.05)

    env = make_task("pinball-g")
    paths = []
    for i in range(2):
        torch.manual_seed(20 + i)
        actor = Actor(4, env.action_space, std_min=0.2)
        with torch.no_grad():
            actor.std_head.bias.fill_(-50.0)
        paths.append(save_source(tmp_path / f"s{i}.pt", actor, env.observation_space,
                                 env.action_space, task="pinball-G1", hidden=64,
                                 activation="relu"))
    sources = [load_source(p, env) for p in paths]
    assert [s.actor.std_min for s in sources] == [0.2, 0.2]
    stack = SourceStack(sources)
    assert stack.stacked
    _, std = stack(obs)
    np.testing.assert_allclose(std, 0.2, rtol=1e-5)
    # A floor is part of the shape: sources with different floors are not stacked together.
    unfloored = SourcePolicy(Actor(4, env.action_space), sources[1].meta)
    assert not SourceStack([sources[0], unfloored]).stacked
