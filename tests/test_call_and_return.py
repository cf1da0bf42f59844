"""The worker's side of the option module: a rollout's call-and-return played after it, and all
sources evaluated as one batched network."""
import numpy as np
import pytest
import torch

from a3c_ptf.call_and_return import (SourceStack, active_source_params, applicability_mask,
                                     evaluate_sources)
from a3c_ptf.networks import Actor, OptionNetwork
from a3c_ptf.options import EpsilonSchedule
from a3c_ptf.call_and_return import CallAndReturn
from a3c_ptf.sources import load_source
from tests.fakes import fake_sources

OBS, N = 6, 3


class Counters:
    """Just the counters CallAndReturn reads (ε): option learning started at episode 0."""

    def __init__(self, episodes=0):
        self.values = {"learning_start_episode": 0, "episodes": episodes}

    def counter(self, name):
        return self.values[name]

    def option_version(self):
        return 0

    def pull_option_network(self, net):
        return 0


def _options(seed, epsilon=0.3):
    torch.manual_seed(seed)
    net = OptionNetwork(OBS, N, hidden=(8, 8))
    with torch.no_grad():  # β spread over (0, 1) so that some options terminate and some do not
        net.beta_head.weight.mul_(8.0)
    return CallAndReturn(net, Counters(), EpsilonSchedule(epsilon, epsilon, 0.0),
                         np.random.default_rng(seed))


@pytest.mark.parametrize("episode_ended,ties", [(False, False), (True, False), (False, True)])
def test_a_rollout_played_after_it_is_the_step_by_step_call_and_return(episode_ended, ties):
    # Same seed, same draws in the same order: the batched path must give the very options,
    # terminations and counts that calling after_step after every step gives.
    states = np.random.default_rng(0).random((33, OBS), dtype=np.float32)  # s_0 … s_32
    batch, stepwise = _options(1), _options(1)
    if ties:  # every Q(s, ·) equal: the greedy choice is a random tie-break each time
        for opts in (batch, stepwise):
            with torch.no_grad():
                opts.net.q_head.weight.zero_()
                opts.net.q_head.bias.zero_()
    batch.begin_episode(states[0])
    stepwise.begin_episode(states[0])

    got, got_beta = batch.play_rollout(states, episode_ended)

    want = []
    for t in range(32):
        want.append(stepwise.option)
        stepwise.count_step()
        if t < 31 or not episode_ended:
            stepwise.after_step(states[t + 1])
    np.testing.assert_array_equal(got, want)
    assert batch.option == stepwise.option  # the option the next rollout starts with
    assert batch.episode_switches == stepwise.episode_switches > 0
    np.testing.assert_array_equal(batch.episode_option_steps, stepwise.episode_option_steps)
    assert batch.episode_option_steps.sum() == 32
    # β(s_t, o_t) for Eq. (7), as the torch network gives it on the rollout batch
    want_beta = batch.active_beta(torch.as_tensor(states[:32]), torch.as_tensor(got))
    np.testing.assert_allclose(got_beta, want_beta.numpy(), rtol=1e-5, atol=1e-6)
    # Q(s_t, ·), kept for the worker's diagnostics and value gate, as the torch network gives it
    want_q = batch.option_values(torch.as_tensor(states[:32]))
    np.testing.assert_allclose(batch.rollout_q, want_q.numpy(), rtol=1e-5, atol=1e-6)


def test_an_option_that_never_terminates_stays_for_the_whole_rollout():
    options = _options(2, epsilon=1.0)
    with torch.no_grad():
        options.net.beta_head.weight.zero_()
        options.net.beta_head.bias.fill_(-30.0)  # β ≈ 1e-13
    states = np.random.default_rng(1).random((11, OBS), dtype=np.float32)
    options.begin_episode(states[0])
    got, beta = options.play_rollout(states, episode_ended=False)
    assert (got == got[0]).all() and options.option == got[0] and options.episode_switches == 0
    assert (beta < 1e-12).all()


def test_a_stack_of_sources_gives_what_each_source_gives(tmp_path):
    discrete = [load_source(p) for p in fake_sources(tmp_path / "d", "grid-G1", n=4)]
    continuous = [load_source(p) for p in fake_sources(tmp_path / "c", "pinball-G1", n=3)]
    for sources, dim in ((discrete, 53), (continuous, 4)):
        stack = SourceStack(sources)
        assert stack.stacked
        obs = torch.randn(32, dim)
        want, got = evaluate_sources(sources, obs), stack(obs)
        assert len(got) == len(want)
        for w, g in zip(want, got):
            assert g.shape == w.shape
            torch.testing.assert_close(g, w)


def test_a_stacks_one_call_targets_are_the_mask_and_the_active_sources_of_its_outputs(tmp_path):
    # SourceStack.targets (sources, mask and active sources compiled as one call) against the
    # sources' outputs, applicability_mask on them and the active rows indexed in numpy.
    discrete = [load_source(p) for p in fake_sources(tmp_path / "d", "grid-G1", n=4)]
    continuous = [load_source(p) for p in fake_sources(tmp_path / "c", "pinball-G1", n=3)]
    rng = np.random.default_rng(0)
    for sources, dim in ((discrete, 53), (continuous, 4)):
        stack = SourceStack(sources)
        obs = torch.randn(32, dim)
        params = stack(obs)
        if stack.discrete:  # each source's own choice on some steps, so that the mask has ones
            actions = torch.as_tensor(rng.integers(0, 4, 32))
            actions[:8] = params[0][:8, 1].argmax(-1)
        else:
            actions = torch.as_tensor(rng.uniform(-1, 1, (32, 2)), dtype=torch.float32)
            actions[:8] = params[0][:8, 1]
        options = torch.as_tensor(rng.integers(0, len(sources) + 1, 32))  # n: π itself
        for active, self_option in ((True, True), (False, False)):
            got, mask, chosen = stack.targets(obs, actions, options, 0.5, active, self_option)
            for g, w in zip(got, params):
                torch.testing.assert_close(g, w)
            want = applicability_mask(params, actions, options, 0.5, active, self_option)
            np.testing.assert_array_equal(mask, want)
            assert mask[:8, 1].all() and 0 < mask[:, :len(sources)].mean() < 1
            rows = np.minimum(options.numpy(), len(sources) - 1)
            for c, p in zip(chosen, active_source_params(params, rows)):
                np.testing.assert_array_equal(c, p)


@pytest.mark.parametrize("domain,dim", [("grid-G1", 53), ("pinball-G1", 4)])
@pytest.mark.parametrize("episode_ended", [False, True])
def test_the_options_played_with_the_sources_in_one_call_are_those_played_apart(
        tmp_path, domain, dim, episode_ended):
    # CallAndReturn.play_with_sources (option network, call-and-return, sources, mask, active
    # sources and the rollout's means in one compiled call) against play_rollout, then
    # SourceStack.targets and numpy, from the same draws; and its fallback path for sources that
    # cannot be stacked.
    sources = [load_source(p) for p in fake_sources(tmp_path, domain, n=N)]
    states = np.random.default_rng(2).random((26, dim), dtype=np.float32)
    rng = np.random.default_rng(3)
    actions = (rng.integers(0, 4, 25) if dim == 53
               else rng.uniform(-1, 1, (25, 2)).astype(np.float32))
    stack = SourceStack(sources)
    fallback = SourceStack(sources)
    fallback.stacked = False
    runs = []
    for how in ("apart", "fused", "fallback"):
        torch.manual_seed(0)
        net = OptionNetwork(dim, N + 1, hidden=(8, 8))
        with torch.no_grad():
            net.beta_head.weight.mul_(8.0)
        options = CallAndReturn(net, Counters(), EpsilonSchedule(0.3, 0.3, 0.0),
                                np.random.default_rng(5))
        options.begin_episode(states[0])
        if how == "apart":
            o, beta = options.play_rollout(states, episode_ended)
            stacked, mask, source = stack.targets(states[:25], actions, o, 0.5, True, True)
            q = options.rollout_q
            stats = {"option_value": q.mean(), "option_value_spread": (q.max(1) - q.min(1)).mean(),
                     "beta": beta.mean(), "epsilon": 0.3}
            played = (o, beta, stacked, mask, source, stats)
        else:
            played = options.play_with_sources(stack if how == "fused" else fallback, states,
                                               actions, episode_ended, 0.5, True, True)
        runs.append((played, options.option, options.episode_switches,
                     options.episode_option_steps.copy()))
    (want, *want_state), *others = runs
    for got, *got_state in others:
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_allclose(got[1], want[1], rtol=1e-5)
        for g, w in zip(got[2], want[2]):
            assert isinstance(g, np.ndarray)
            np.testing.assert_allclose(g, w.numpy(), rtol=1e-5, atol=1e-7)
        np.testing.assert_array_equal(got[3], want[3])
        for g, w in zip(got[4], want[4]):
            np.testing.assert_allclose(g, w, rtol=1e-5, atol=1e-7)
        assert got[5] == pytest.approx(want[5], rel=1e-5)
        for g, w in zip(got_state, want_state):
            np.testing.assert_array_equal(g, w)
    assert 0 < want[3][:, :N].mean() < 1 and (want[3][:, N] == 1).all()


@pytest.mark.parametrize("domain,dim", [("grid-G1", 53), ("pinball-G1", 4)])
def test_the_sources_memo_gives_a_state_what_the_sources_compute(tmp_path, monkeypatch,
                                                                   domain, dim):
    # memo_sources_forward on rollouts that revisit states (twice within one rollout, and
    # across rollouts): the outputs of sources_forward, the repeats counted as hits; a memo
    # that fills with states never seen again is dropped, and the rollouts go on without it.
    import a3c_ptf.call_and_return as car
    from a3c_ptf import rollout_kernel

    monkeypatch.setattr(car, "MEMO_ENTRIES", 16)
    stack = SourceStack([load_source(p) for p in fake_sources(tmp_path, domain, n=N)])
    rng = np.random.default_rng(4)
    cells = rng.random((10, dim), dtype=np.float32) * (rng.random((10, dim)) < 0.6)  # 9 states
    cells[0, 0] = 0.0
    cells[1] = cells[0]
    cells[1, 0] = -0.0  # equal to 0.0: the same state
    for rollout in range(3):
        states = cells[rng.integers(0, 10, 25)]
        if rollout == 0:  # every state, some twice: all computed (nothing stored before)
            states[:10] = cells
        want = rollout_kernel.sources_forward(states, *stack._args)
        got = rollout_kernel.memo_sources_forward(states, stack.memo, True, *stack._args)
        for g, w in zip(got, want):
            np.testing.assert_allclose(g, w, rtol=1e-6, atol=1e-7)
    assert stack.memo_counts == {"entries": 9, "lookups": 75, "hits": 50}
    stack.check_memo()
    assert stack.memo_on
    fresh = rng.random((25, dim), dtype=np.float32)  # never seen again: 7 stored, 18 not
    got = rollout_kernel.memo_sources_forward(fresh, stack.memo, True, *stack._args)
    np.testing.assert_allclose(got[0], rollout_kernel.sources_forward(fresh, *stack._args)[0],
                               rtol=1e-6, atol=1e-7)
    assert stack.memo_counts["entries"] == 16
    stack.check_memo()  # full, 50 of 100 found: kept
    assert stack.memo_on
    for _ in range(2):
        rollout_kernel.memo_sources_forward(rng.random((25, dim), dtype=np.float32),
                                            stack.memo, True, *stack._args)
    stack.check_memo()  # 50 of 150: dropped
    assert not stack.memo_on
    got = rollout_kernel.memo_sources_forward(fresh, stack.memo, stack.memo_on, *stack._args)
    np.testing.assert_allclose(got[0], rollout_kernel.sources_forward(fresh, *stack._args)[0],
                               rtol=1e-6, atol=1e-7)


def test_sources_of_different_shapes_fall_back_to_one_call_each(tmp_path):
    import gymnasium as gym
    from a3c_ptf.sources import SourcePolicy

    space = gym.spaces.Discrete(4)
    sources = [SourcePolicy(Actor(53, space, hidden=(64, 64)), {}),
               SourcePolicy(Actor(53, space, hidden=(32, 32)), {})]
    stack = SourceStack(sources)
    assert not stack.stacked
    obs = torch.randn(5, 53)
    torch.testing.assert_close(stack(obs)[0], evaluate_sources(sources, obs)[0])


def test_with_the_budget_clock_epsilon_counts_steps_not_episodes():
    """ε by the budget clock: 950 of its 6000 t-units after learning starts, ε is at its end."""
    counters = Counters(episodes=3)
    net = OptionNetwork(OBS, N, hidden=(8, 8))
    schedule = EpsilonSchedule(1.0, 0.05, 1e-3)
    options = CallAndReturn(net, counters, schedule, np.random.default_rng(0),
                            budget=(600_000, 1000))
    counters.values["env_steps"] = 1000 + 50_000  # t = 500 since learning started
    assert options.epsilon == pytest.approx(0.5)
    counters.values["env_steps"] = 1000 + 95_000  # t = 950
    assert options.epsilon == pytest.approx(0.05)
    by_episodes = CallAndReturn(net, counters, schedule, np.random.default_rng(0))
    assert by_episodes.epsilon == pytest.approx(0.997)  # 3 episodes since learning started


def test_a_std_ceiling_caps_every_continuous_sources_sigma_and_nothing_else(tmp_path):
    # A source whose tanh mean saturated can grow σ without bound (reacher-R2: up to 13.5 on
    # actions in [-1, 1]); with --source-std-ceiling the stack (the cross-entropy's and the
    # applicability mask's only view of the sources) takes σ as at most the ceiling.
    continuous = [load_source(p) for p in fake_sources(tmp_path / "c", "pinball-G1", n=3)]
    obs = torch.randn(16, 4)
    mean, std = SourceStack(continuous)(obs)
    ceiling = float(std.median())
    got_mean, got_std = SourceStack(continuous, std_ceiling=ceiling)(obs)
    torch.testing.assert_close(got_mean, mean)
    torch.testing.assert_close(got_std, std.clamp_max(ceiling))
    assert (std > ceiling).any() and (got_std <= ceiling).all()
    discrete = [load_source(p) for p in fake_sources(tmp_path / "d", "grid-G1", n=2)]
    obs = torch.randn(4, 53)
    torch.testing.assert_close(SourceStack(discrete, std_ceiling=0.1)(obs)[0],
                               SourceStack(discrete)(obs)[0])  # probabilities are left alone


@pytest.mark.parametrize("domain,dim,flags", [
    ("grid-G1", 53, {}),
    ("grid-G1", 53, {"self_option": True}),
    ("grid-G1", 53, {"transfer_gate": "value", "transfer_weight": "time"}),
    ("grid-G1", 53, {"transfer_scale": "relative", "transfer_weight": "constant"}),
    ("pinball-G1", 4, {"imitate_std": False, "source_mean_limit": 0.8}),
    ("pinball-G1", 4, {"source_std_floor": 0.3, "imitate_mean_only": True}),
])
def test_eq7s_term_computed_in_the_rollouts_call_is_the_one_computed_apart(tmp_path, domain,
                                                                           dim, flags):
    # PolicyWorker.play_with_transfer: with stacked sources Eq. (7)'s weights, diagnostics, L_H
    # and its gradient come from the rollout's compiled call; with sources that cannot be
    # stacked, from TransferTerm in numpy. Both must leave the same gradient on π.
    from a3c_ptf.config import Config
    from torch.distributions import Categorical, Normal
    from types import SimpleNamespace
    from workers.policy_worker import PolicyWorker

    cfg = Config(algo="ptf-a3c", task="grid-g" if dim == 53 else "pinball-g", imitation_coef=0.7,
                 **flags)
    sources = [load_source(p) for p in fake_sources(tmp_path, domain, n=N)]
    states = np.random.default_rng(2).random((26, dim), dtype=np.float32)
    rng = np.random.default_rng(3)
    discrete = dim == 53
    actions = (rng.integers(0, 4, 25) if discrete
               else rng.uniform(-1, 1, (25, 2)).astype(np.float32))
    torch.manual_seed(4)
    net = torch.nn.Linear(dim, 4)  # four actions, or μ and σ of two
    obs = torch.from_numpy(states[:25])
    values = torch.linspace(-0.5, 0.5, 25).requires_grad_()
    runs = []
    for stacked in (True, False):
        torch.manual_seed(0)
        option_net = OptionNetwork(dim, N + cfg.self_option, hidden=(8, 8))
        with torch.no_grad():
            option_net.beta_head.weight.mul_(8.0)
        options = CallAndReturn(option_net, Counters(episodes=700), EpsilonSchedule(0.3, 0.3, 0.0),
                                np.random.default_rng(5))
        options.begin_episode(states[0])
        stack = SourceStack(sources)
        stack.stacked = stacked
        worker = PolicyWorker.__new__(PolicyWorker)
        worker.cfg, worker.options, worker.evaluate_sources = cfg, options, stack
        worker.sources, worker.seams = sources, SimpleNamespace(counter=options.seams.counter)
        out = net(obs)
        dist = (Categorical(logits=out, validate_args=False) if discrete else
                Normal(torch.tanh(out[:, :2]), torch.nn.functional.softplus(out[:, 2:]) + 1e-5,
                       validate_args=False))
        played, term = worker.play_with_transfer(states, actions, False, dist, values, obs)
        assert (played.transfer is not None) == stacked
        params = list(net.parameters())
        for p in params:
            p.grad = None
        report = {}
        term.attach(dist, params, report)
        term.backward(-(dist.log_prob(torch.as_tensor(actions)).sum()))
        term.after_backward(params, report)
        runs.append((term.weights, report, [p.grad.clone() for p in params]))
    (weights, report, grads), (want_weights, want_report, want_grads) = runs
    np.testing.assert_allclose(weights, want_weights, rtol=1e-6)
    assert 0 < weights.max() and (cfg.transfer_gate == "none" and not cfg.self_option
                                  or weights.min() == 0)
    assert report.keys() == want_report.keys()
    for key, want in want_report.items():
        assert report[key] == pytest.approx(want, rel=1e-5, abs=1e-7), key
    for g, w in zip(grads, want_grads):
        torch.testing.assert_close(g, w, rtol=1e-5, atol=1e-6)
