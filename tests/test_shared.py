"""SharedAdam, gradient hand-over, parameter copy and ParameterStore (Alg. 1 l. 4, 22, Hogwild), across spawn'ed processes."""
import copy
import io
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from torch import nn

from a3c_ptf.config import Config
from a3c_ptf.shared import (KeptGradients, ParameterStore, SharedAdam, copy_parameters_,
                             flat_view, flatten_parameters_, hand_over_gradients,
                             set_learning_rate)


def _linear(weight: list[float], bias: float) -> nn.Linear:
    layer = nn.Linear(len(weight), 1)
    with torch.no_grad():
        layer.weight.copy_(torch.tensor([weight]))
        layer.bias.fill_(bias)
    return layer


def test_shared_adam_state_is_eager_shared_and_tensor_valued():
    model = _linear([1.0, 2.0], 0.5)
    opt = SharedAdam(model.parameters(), lr=0.1)
    for p in model.parameters():
        state = opt.state[p]
        assert torch.is_tensor(state["step"]) and state["step"].dtype == torch.float32 and state["step"].dim() == 0
        assert float(state["step"]) == 0.0
        assert all(state[k].is_shared() for k in ("step", "exp_avg", "exp_avg_sq"))
        assert float(state["exp_avg"].abs().sum()) == 0.0


@pytest.mark.parametrize("foreach", [False, True])
def test_shared_adam_matches_torch_adam(foreach: bool):
    torch.manual_seed(0)
    a = nn.Sequential(nn.Linear(5, 8), nn.ReLU(), nn.Linear(8, 3))
    b = copy.deepcopy(a)
    opt_a = SharedAdam(a.parameters(), lr=1e-2)
    opt_b = torch.optim.Adam(b.parameters(), lr=1e-2, foreach=foreach)
    x = torch.randn(16, 5)
    for _ in range(20):
        for net, opt in ((a, opt_a), (b, opt_b)):
            opt.zero_grad()
            net(x).pow(2).mean().backward()
            opt.step()
    for pa, pb in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(pa, pb, rtol=1e-6, atol=1e-7)
    for p in a.parameters():
        torch.testing.assert_close(opt_a.state[p]["exp_avg_sq"], opt_b.state[dict(
            zip(a.parameters(), b.parameters()))[p]]["exp_avg_sq"], rtol=1e-6, atol=1e-12)
    assert float(opt_a.state[a[0].weight]["step"]) == 20.0
    assert all(t.is_shared() for st in opt_a.state.values() for t in st.values())  # updated in place


def _mlp_pair():
    torch.manual_seed(0)
    a = nn.Sequential(nn.Linear(5, 7), nn.Tanh(), nn.Linear(7, 3))
    b = copy.deepcopy(a)
    flatten_parameters_(list(b.parameters()), shared=True)
    return a, b


def test_a_flat_group_takes_the_same_steps_as_the_per_parameter_one():
    a, b = _mlp_pair()
    assert all(torch.equal(p, q) for p, q in zip(a.parameters(), b.parameters()))  # values kept
    opt_a, opt_b = SharedAdam(a.parameters(), lr=1e-2), SharedAdam(b.parameters(), lr=1e-2)
    group = opt_b.param_groups[0]
    for key in ("exp_avg", "exp_avg_sq", "step"):  # the moments and counts laid out flat too
        assert flat_view([opt_b.state[p][key] for p in b.parameters()]) is not None
    kept = KeptGradients(list(b.parameters()), 4)
    for i in range(30):
        x = torch.randn(9, 5)
        for p in a.parameters():
            p.grad = None
        a(x).pow(2).sum().backward()
        opt_a.step()
        kept.zero_()
        b(x).pow(2).sum().backward()
        assert opt_b._flat_group(0, group, [p.grad for p in b.parameters()]) is not None
        opt_b.step()
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)  # elementwise ops: the very same numbers
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(opt_a.state[p]["exp_avg_sq"], opt_b.state[q]["exp_avg_sq"])
    # a checkpoint's state loads into the flat tensors, which keep their layout
    buf = io.BytesIO()
    torch.save(opt_b.state_dict(), buf)
    buf.seek(0)
    opt_b.load_state_dict(torch.load(buf))
    assert opt_b._flat_group(0, group, [p.grad for p in b.parameters()]) is not None
    assert float(opt_b.state[b[0].weight]["step"]) == 30.0


def test_unequal_step_counts_or_a_missing_gradient_take_the_per_parameter_step():
    a, b = _mlp_pair()
    opt_a, opt_b = SharedAdam(a.parameters(), lr=1e-2), SharedAdam(b.parameters(), lr=1e-2)
    kept = KeptGradients(list(b.parameters()), 4)
    x = torch.randn(9, 5)
    for net, opt, last_only in ((a, opt_a, True), (b, opt_b, True), (a, opt_a, False),
                                (b, opt_b, False)):
        if net is b:
            kept.zero_()
        else:
            for p in net.parameters():
                p.grad = None
        net(x).pow(2).sum().backward()
        if last_only:  # only the last layer steps: its counts run ahead of the first's
            net[0].weight.grad = net[0].bias.grad = None
        opt.step()
    for p, q in zip(a.parameters(), b.parameters()):
        assert torch.equal(p, q)
    assert [float(opt_b.state[p]["step"]) for p in b.parameters()] == [1.0, 1.0, 2.0, 2.0]


def test_kept_gradients_clip_as_torch_clips_and_rebind_once_unbound():
    a, b = _mlp_pair()
    kept = KeptGradients(list(b.parameters()), 2, 2)
    x = torch.randn(9, 5) * 10
    for max_norm in (0.5, 1e6):
        for p in a.parameters():
            p.grad = None
        a(x).pow(2).sum().backward()
        kept.zero_()
        b(x).pow(2).sum().backward()
        assert kept.bound()
        norms = [float(torch.nn.utils.clip_grad_norm_(list(a[0].parameters()), max_norm)),
                 float(torch.nn.utils.clip_grad_norm_(list(a[2].parameters()), max_norm))]
        assert [kept.clip_(0, max_norm), kept.clip_(1, max_norm)] == pytest.approx(norms, rel=1e-5)
        for p, q in zip(a.parameters(), b.parameters()):
            torch.testing.assert_close(q.grad, p.grad, rtol=1e-5, atol=1e-7)
    for p in b.parameters():  # as an update without every gradient unbinds them
        p.grad = None
    assert not kept.bound() and all(p.grad is None for p in b.parameters())
    b(x).sum().backward()  # autograd's own tensors, until the next zero_
    assert not kept.bound()
    kept.zero_()
    assert kept.bound() and float(kept.flat.abs().sum()) == 0.0


def test_a_torn_hogwild_snapshot_cannot_make_a_huge_step():
    # Another worker's first gradient already in m but not yet in v (v = 0): torch's Adam would
    # step lr·m̂/eps = 1e-3·(0.9·0.1/0.1)/1e-8 ≈ 1e5; the normalised step is clipped to 10.
    p = nn.Parameter(torch.zeros(3))
    opt = SharedAdam([p], lr=1e-3)
    state = opt.state[p]
    state["exp_avg"].copy_(torch.tensor([0.1, 0.0, 0.0]))  # another worker's m, v not yet written
    p.grad = torch.tensor([0.0, 1.0, 0.0])
    opt.step()
    with torch.no_grad():
        assert float(p[0]) == pytest.approx(-0.01)  # lr·10: clipped at the bound, not −1e5
        assert float(p[1]) == pytest.approx(-1e-3, rel=1e-4)  # a consistent coordinate: lr·1
        assert float(p[2]) == 0.0


def test_state_dict_round_trip_keeps_the_shared_tensors():
    torch.manual_seed(0)
    a = nn.Linear(3, 2)
    opt_a = SharedAdam(a.parameters(), lr=1e-2)
    a(torch.randn(4, 3)).sum().backward()
    opt_a.step()
    buffer = io.BytesIO()
    torch.save(opt_a.state_dict(), buffer)
    buffer.seek(0)
    loaded = torch.load(buffer, weights_only=True)

    b = copy.deepcopy(a)
    opt_b = SharedAdam(b.parameters(), lr=1e-3)
    before = {id(t) for p in b.parameters() for t in opt_b.state[p].values()}
    opt_b.load_state_dict(loaded)
    assert opt_b.param_groups[0]["lr"] == 1e-3  # the run's own: `--resume RUN --lr X` steps at X
    for pa, pb in zip(a.parameters(), b.parameters()):
        for key in ("step", "exp_avg", "exp_avg_sq"):
            assert torch.equal(opt_a.state[pa][key], opt_b.state[pb][key])
            assert opt_b.state[pb][key].is_shared()
            assert id(opt_b.state[pb][key]) in before  # loaded in place: running workers see it
    assert float(opt_b.state[b.weight]["step"]) == 1.0


@pytest.mark.parametrize("counts, lr", [({"env_steps": 0, "episodes": 0}, 4e-4),
                                        ({"env_steps": 250, "episodes": 1}, 3e-4),
                                        ({"env_steps": 500, "episodes": 2}, 2e-4),
                                        ({"env_steps": 600, "episodes": 9}, 0.0),
                                        ({"env_steps": 2000, "episodes": 9}, 0.0)])
def test_the_linear_anneal_falls_to_zero_at_the_budget_whichever_comes_first(counts, lr):
    """--lr-anneal linear: lr·(1 − share of the budget spent), the episodes' share where that
    budget is set and further along (9 of 9 episodes spends it at 600 of 1,000 steps)."""
    opt = SharedAdam(nn.Linear(2, 1).parameters(), lr=4e-4)
    cfg = Config(lr=4e-4, lr_anneal="linear", total_steps=1000, total_episodes=9)
    set_learning_rate(opt, cfg, counts.__getitem__)
    assert opt.param_groups[0]["lr"] == pytest.approx(lr, abs=1e-12)
    assert cfg.learning_rate(counts.__getitem__) == pytest.approx(lr, abs=1e-12)


def test_without_the_anneal_the_learning_rate_is_left_alone():
    opt = SharedAdam(nn.Linear(2, 1).parameters(), lr=1e-3)
    set_learning_rate(opt, Config(lr=4e-4), {"env_steps": 500, "episodes": 0}.__getitem__)
    assert opt.param_groups[0]["lr"] == 1e-3


def test_hand_over_gradients_do_not_pile_up():
    # loss = (w·x)², w = 2, x = 3 → ∂loss/∂w = 2·w·x² = 36, the same at every update from w = 2
    local = nn.Linear(1, 1, bias=False)
    shared = nn.Linear(1, 1, bias=False)
    with torch.no_grad():
        local.weight.fill_(2.0)
        shared.weight.fill_(2.0)
    opt = SharedAdam(shared.parameters(), lr=0.1)
    x = torch.tensor([[3.0]])
    for _ in range(2):
        local.zero_grad()
        local(x).pow(2).sum().backward()
        hand_over_gradients(local, shared)
        assert float(shared.weight.grad) == 36.0  # not 72 the second time
        opt.step()
        opt.zero_grad()
    local.zero_grad()
    hand_over_gradients(local, shared)
    assert shared.weight.grad is None


def test_copy_parameters_in_place():
    src, dst = _linear([1.0, 2.0], 0.5), _linear([0.0, 0.0], 0.0)
    ptr = dst.weight.data_ptr()
    copy_parameters_(dst, src)
    assert torch.equal(dst.weight, src.weight) and float(dst.bias.detach()) == 0.5
    assert dst.weight.data_ptr() == ptr and isinstance(dst.weight, nn.Parameter) and dst.weight.requires_grad


def _adam_child(model: nn.Linear, opt: SharedAdam) -> None:
    """Child process: one optimizer step with all-ones gradients on the shared model."""
    torch.set_num_threads(1)
    params = list(model.parameters())
    assert all(p is q for p, q in zip(params, opt.param_groups[0]["params"]))
    for p in params:
        p.grad = torch.ones_like(p)
    opt.step()


def _run_child(target, *args) -> None:
    """``target(*args)`` in a spawned process, which must exit cleanly within 30 s."""
    child = mp.get_context("spawn").Process(target=target, args=args)
    child.start()
    child.join(timeout=30)
    assert child.exitcode == 0


def test_child_process_step_updates_parent_parameters_and_moments():
    model = _linear([1.0, 2.0], 0.5)
    model.share_memory()
    opt = SharedAdam(model.parameters(), lr=0.1)
    _run_child(_adam_child, model, opt)
    # first Adam step with g = 1: m = 0.1, v = 0.001, m̂/(√v̂ + ε) = 1/(1 + 1e−8) → θ −= 0.1
    torch.testing.assert_close(model.weight.detach(), torch.tensor([[0.9, 1.9]]))
    torch.testing.assert_close(model.bias.detach(), torch.tensor([0.4]))
    state = opt.state[model.weight]
    assert float(state["step"]) == 1.0
    torch.testing.assert_close(state["exp_avg"], torch.full((1, 2), 0.1))
    torch.testing.assert_close(state["exp_avg_sq"], torch.full((1, 2), 0.001))


def _flat_adam_child(model: nn.Linear, opt: SharedAdam) -> None:
    """Child process: a flat local copy's kept gradients of all ones, applied in one flat step."""
    torch.set_num_threads(1)
    local = copy.deepcopy(model)
    flatten_parameters_(list(local.parameters()))
    kept = KeptGradients(list(local.parameters()), 2)
    kept.zero_()
    kept.flat.fill_(1.0)
    grads = [p.grad for p in local.parameters()]
    assert opt._flat_group(0, opt.param_groups[0], grads) is not None  # sent, still flat
    opt.apply(grads)


def test_a_child_takes_the_flat_step_on_the_parents_flat_parameters():
    model = _linear([1.0, 2.0], 0.5)
    flatten_parameters_(list(model.parameters()), shared=True)
    opt = SharedAdam(model.parameters(), lr=0.1)
    _run_child(_flat_adam_child, model, opt)
    torch.testing.assert_close(model.weight.detach(), torch.tensor([[0.9, 1.9]]))
    torch.testing.assert_close(model.bias.detach(), torch.tensor([0.4]))
    assert [float(opt.state[p]["step"]) for p in model.parameters()] == [1.0, 1.0]


def _store_child(store: ParameterStore) -> None:
    """Child process: pull (expects version 1, all 7s), then publish all 3s as version 2."""
    torch.set_num_threads(1)
    local = _linear([0.0, 0.0], 0.0)
    assert store.pull_into(local) == 1
    assert float(local.weight.detach().sum()) == 14.0 and float(local.bias.detach()) == 7.0
    with torch.no_grad():
        for p in local.parameters():
            p.fill_(3.0)
    assert store.publish(local) == 2


def test_parameter_store_across_processes():
    model = _linear([1.0, 2.0], 0.5)
    store = ParameterStore(model)
    assert store.version == 0
    with torch.no_grad():
        for p in model.parameters():
            p.fill_(7.0)
    assert store.publish(model) == 1
    child = mp.get_context("spawn").Process(target=_store_child, args=(store,))
    child.start()
    child.join(timeout=30)
    assert child.exitcode == 0
    assert store.version == 2
    fresh = _linear([0.0, 0.0], 0.0)
    assert store.pull_into(fresh) == 2
    assert torch.equal(fresh.weight.detach(), torch.tensor([[3.0, 3.0]])) and float(fresh.bias.detach()) == 3.0


def test_parameter_store_initial_values_seqlock_and_shape_check():
    model = _linear([1.0, 2.0], 0.5)
    store = ParameterStore(model)
    fresh = _linear([0.0, 0.0], 0.0)
    assert store.pull_into(fresh) == 0 and float(fresh.bias.detach()) == 0.5  # version 0 = construction values
    store._seq.add_(1)  # a writer half-way through a publication
    with pytest.raises(TimeoutError):
        store.pull_into(fresh, timeout_s=0.05)
    store._seq.add_(1)
    assert store.version == 1
    with pytest.raises(ValueError):
        store.pull_into(nn.Linear(3, 1))


def test_parameter_store_follows_parameters_moved_to_other_storage():
    # The option learner pulls into its network, then moves its parameters into one flat
    # buffer (option_steps._linear_blocks): later publications must read the moved ones.
    model = _linear([1.0, 2.0], 0.5)
    store = ParameterStore(model)
    store.pull_into(model)
    with torch.no_grad():
        model.weight.data = torch.tensor([[4.0, 5.0]])
        model.bias.data = torch.tensor(6.0).reshape(1)
    store.publish(model)
    fresh = _linear([0.0, 0.0], 0.0)
    store.pull_into(fresh)
    assert fresh.weight.detach().tolist() == [[4.0, 5.0]] and fresh.bias.detach().tolist() == [6.0]
    fresh.weight.data = torch.zeros(1, 2)  # and a reader's moved parameter is pulled into too
    store.pull_into(fresh)
    assert fresh.weight.detach().tolist() == [[4.0, 5.0]]


def test_shared_adam_never_imports_torch_dynamo():
    # torch._disable_dynamo imports torch._dynamo (1.7 s) on the first call of a method it wraps:
    # SharedAdam calls Optimizer's as written, so a run's supervisor never pays for it.
    code = ("import sys, torch\n"
            "from a3c_ptf.shared import SharedAdam\n"
            "net = torch.nn.Linear(2, 1)\n"
            "opt = SharedAdam(net.parameters(), lr=0.1)\n"
            "net(torch.ones(1, 2)).sum().backward(); opt.step()\n"
            "state = opt.state_dict(); opt.load_state_dict(state)\n"
            "assert float(opt.state_dict()['state'][0]['step']) == 1.0\n"
            "print('torch._dynamo' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parent.parent)
    assert out.returncode == 0 and out.stdout.strip() == "False", (out.stdout, out.stderr)
