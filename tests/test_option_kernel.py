"""The compiled option-value step (a3c_ptf/option_kernel.py) against the numpy step it stands in for."""
import copy

import numpy as np
import pytest
import torch

from a3c_ptf.config import Config
from a3c_ptf.networks import OptionNetwork
from a3c_ptf.option_steps import OptionSteps
from tests.test_option_steps import B, N, OBS, _batch

kernel = pytest.importorskip("a3c_ptf.option_kernel")  # numba: requirements.txt


def _pair(hidden=(32, 32), activation="relu", q_tanh=False, obs=OBS, n=N):
    """Two OptionSteps on identical networks (online and target differ), numpy's and compiled."""
    torch.manual_seed(3)
    net = OptionNetwork(obs, n, hidden=hidden, activation=activation, q_tanh=q_tanh)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(3.0)  # more units active
    target = copy.deepcopy(net)
    with torch.no_grad():
        for p in target.parameters():
            p.add_(0.1 * torch.randn_like(p))
    return [OptionSteps(copy.deepcopy(net), copy.deepcopy(target), lr=1e-3) for _ in range(2)]


@pytest.mark.parametrize("obs,n", [(OBS, N), (4, 8)])  # the grid's and pinball's shapes
def test_the_compiled_step_makes_the_numpy_steps_updates(obs, n):
    """300 steps, a target copy every 100 and an Eq. (5) step every third (the trunk's Adam count
    then runs ahead of the Q head's): the parameters, the moments and the step counts stay those
    of the numpy step, to float32 rounding, and so do the losses."""
    numpy_steps, compiled_steps = _pair(obs=obs, n=n)
    compiled = kernel.CompiledValueStep(compiled_steps)
    rng = np.random.default_rng(4)
    start = compiled_steps.adam.flat.copy()
    for i in range(300):
        b = _batch(rng, obs, n)
        args = (b["obs"], b["rewards"], b["next_obs"], b["terminated"], b["masks"], 0.99)
        want = numpy_steps.value_step(*args)
        assert compiled(*args) == pytest.approx(want, rel=1e-5, abs=1e-7)
        if i % 3 == 2:
            options = rng.integers(0, n, B)
            for s in (numpy_steps, compiled_steps):
                s.termination_step(b["next_obs"], options, 0.001)
        if i % 100 == 99:
            for s in (numpy_steps, compiled_steps):
                s.target_flat[:] = s.adam.flat
    assert numpy_steps.adam.t == compiled_steps.adam.t == {"q": 300, "trunk": 400, "beta": 100}
    assert np.abs(compiled_steps.adam.flat - numpy_steps.adam.flat).max() < 1e-5
    assert np.abs(compiled_steps.adam.moments - numpy_steps.adam.moments).max() < 1e-6
    assert np.abs(compiled_steps.adam.flat - start).max() > 1e-2  # it did learn


def test_the_compiled_step_writes_the_networks_own_parameters():
    """The torch module sees its updates (publication and checkpoints read it), and its warm-up
    changes nothing."""
    torch.manual_seed(7)
    net = OptionNetwork(OBS, N)
    steps = OptionSteps(net, copy.deepcopy(net), lr=1e-3)
    compiled = kernel.CompiledValueStep(steps)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    moments = steps.adam.moments.copy()
    compiled.warm_up(B, N)
    assert all(torch.equal(v, before[k]) for k, v in net.state_dict().items())
    assert np.array_equal(steps.adam.moments, moments)
    assert steps.adam.t == {"q": 0, "trunk": 0, "beta": 0}
    b = _batch(np.random.default_rng(5))
    compiled(b["obs"], b["rewards"], b["next_obs"], b["terminated"], b["masks"], 0.99)
    changed = {k for k, v in net.state_dict().items() if not torch.equal(v, before[k])}
    assert changed == {k for k in before if not k.startswith("beta_head")}  # Q head and trunk


@pytest.mark.parametrize("kwargs", [{"hidden": (20,), "activation": "relu6", "q_tanh": True},
                                    {"hidden": (32, 32), "activation": "tanh"},
                                    {"hidden": (32, 32, 32)}])
def test_other_option_networks_are_refused_with_the_reason(kwargs):
    _, steps = _pair(**kwargs)
    assert "two relu layers" in kernel.CompiledValueStep.supports(steps)
    with pytest.raises(ValueError, match="two relu layers"):
        kernel.CompiledValueStep(steps)


def test_the_double_max_is_refused():
    _, steps = _pair()
    b = _batch(np.random.default_rng(6))
    with pytest.raises(ValueError, match="double max"):
        kernel.CompiledValueStep(steps)(b["obs"], b["rewards"], b["next_obs"], b["terminated"],
                                        b["masks"], 0.99, double_max=True)


@pytest.mark.parametrize("overrides,compiled", [({}, True), ({"option_kernel": "numpy"}, False),
                                                ({"double_max": True}, False),
                                                ({"option_layers": 1, "option_hidden": 20,
                                                  "activation": "relu6", "option_q_tanh": True},
                                                 False)])
def test_the_learner_takes_the_compiled_step_where_it_applies(overrides, compiled):
    """In-process (as --serial builds it) the compiled step is loaded before the first update;
    the authors' network (one relu6 layer of 20, tanh Q) and the double max keep numpy's."""
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    from option_learner import learner_for

    learner = learner_for("grid-gprime", 0, **overrides)
    assert (learner.compiled is not None) == compiled


def test_an_unknown_kernel_is_one_clear_error():
    with pytest.raises(ValueError, match="--option-kernel 'c' is unknown; allowed: numba, numpy"):
        Config(option_kernel="c").validate()


@pytest.mark.parametrize("xi", [0.001, None, "relative", "spread"])
@pytest.mark.parametrize("separate", [False, True])
def test_the_compiled_termination_step_makes_the_numpy_steps_updates(xi, separate):
    """Eq. (5) compiled (CompiledValueStep.termination) against OptionSteps.termination_step,
    for every ξ rule, on batches of many sizes (rollouts end early) between value steps: the
    parameters, the moments of both optimisers and the step counts stay the numpy step's, to
    float32 rounding, and so do the surrogate losses."""
    torch.manual_seed(3)
    net = OptionNetwork(OBS, N)
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(3.0)
    pair = [OptionSteps(copy.deepcopy(net), copy.deepcopy(net), lr=1e-3,
                        separate_optimizers=separate) for _ in range(2)]
    numpy_steps, compiled_steps = pair
    compiled = kernel.CompiledValueStep(compiled_steps)
    rng = np.random.default_rng(6)
    start = compiled_steps.adam.flat.copy()
    for i in range(200):
        rows = int(rng.integers(1, 40))
        next_obs = rng.random((rows, OBS), dtype=np.float32) * (rng.random((rows, OBS)) < 0.5)
        options = rng.integers(0, N, rows)
        want = numpy_steps.termination_step(next_obs, options, xi)
        assert compiled.termination(next_obs, options, xi) == pytest.approx(want, rel=1e-4,
                                                                            abs=1e-6)
        if i % 4 == 3:
            b = _batch(rng)
            args = (b["obs"], b["rewards"], b["next_obs"], b["terminated"], b["masks"], 0.99)
            numpy_steps.value_step(*args)
            compiled(*args)
    for a, c in ((numpy_steps.adam, compiled_steps.adam),
                 (numpy_steps.beta_adam, compiled_steps.beta_adam)):
        assert a.t == c.t
        np.testing.assert_allclose(c.moments, a.moments, rtol=1e-2, atol=2e-6)
    assert compiled_steps.beta_adam.t["beta"] == 200
    assert np.abs(compiled_steps.adam.flat - numpy_steps.adam.flat).max() < 1e-5
    assert np.abs(compiled_steps.adam.flat - start).max() > 1e-2  # it did learn
