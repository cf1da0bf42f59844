"""Deep-CAPS (the paper's baseline, Sec. 5): primitives, the executed option's action (grid and pinball), the widened
applicability mask by hand, and a short end-to-end run."""
import gymnasium as gym
import numpy as np
import torch

from a3c_ptf.caps import caps_applicability_mask, option_action, primitive_actions
from a3c_ptf.config import Config
from a3c_ptf.sources import load_source
from envs.tasks import get_task
from tests.tb import scalars
from tests.fakes import fake_sources
from tests.test_ppo import FakeSeams
from workers.caps import CapsWorker
from workers.driver import n_options
from workers.supervisor import train

PINBALL = [(1, 0), (0, 1), (-1, 0), (0, -1), (0, 0)]


def test_primitive_actions():
    assert primitive_actions(gym.spaces.Discrete(4)) == [0, 1, 2, 3]
    box2 = primitive_actions(gym.spaces.Box(-1, 1, (2,), np.float32))
    assert [tuple(a) for a in box2] == PINBALL and box2[0].dtype == np.float32
    box3 = primitive_actions(gym.spaces.Box(-0.5, 2, (3,), np.float32))  # clipped into the box
    assert [tuple(a) for a in box3] == [(1, 0, 0), (0, 1, 0), (0, 0, 1), (-0.5, 0, 0),
                                        (0, -0.5, 0), (0, 0, -0.5), (0, 0, 0)]


def test_caps_mask_discrete_by_hand():
    # 2 sources over 4 actions: greedy actions 2 and 0; primitives 0..3 → 6 options.
    probs = torch.tensor([[[0.1, 0.2, 0.6, 0.1], [0.7, 0.1, 0.1, 0.1]],
                          [[0.1, 0.2, 0.6, 0.1], [0.7, 0.1, 0.1, 0.1]]])
    actions = torch.tensor([2, 0])
    options = torch.tensor([1, 5])  # step 0: source 1 active; step 1: primitive "3" active
    mask = caps_applicability_mask((probs,), [0, 1, 2, 3], actions, options)
    # step 0, a = 2: source 0 (greedy 2), o = 1 itself, primitive 2 (option 4)
    # step 1, a = 0: source 1 (greedy 0), primitive 0 (option 2), o = 5 itself
    expected = torch.tensor([[1, 1, 0, 0, 1, 0], [0, 1, 1, 0, 0, 1]], dtype=torch.float32)
    torch.testing.assert_close(mask, expected)


def test_caps_mask_continuous_by_hand():
    # one source, μ = (0.5, 0), σ = (0.5, 0.1), k = 1 → box [0, 1] × [−0.1, 0.1]
    mean = torch.tensor([[[0.5, 0.0]]]).repeat(3, 1, 1)
    std = torch.tensor([[[0.5, 0.1]]]).repeat(3, 1, 1)
    prims = primitive_actions(gym.spaces.Box(-1, 1, (2,), np.float32))
    actions = torch.tensor([[1.0, 0.0], [0.0, 0.0], [0.3, 0.2]])
    options = torch.tensor([1, 0, 3])
    mask = caps_applicability_mask((mean, std), prims, actions, options, k=1.0)
    # a = (1, 0): source inside, primitive (+1,0) = option 1 (also o); a = (0, 0): source inside
    # (|0 − 0.5| ≤ 0.5), primitive (0,0) = option 5; a = (0.3, 0.2): source outside in y
    # (0.2 > 0.1), no primitive equal, only o = 3.
    expected = torch.tensor([[1, 1, 0, 0, 0, 0], [1, 0, 0, 0, 0, 1], [0, 0, 0, 1, 0, 0]],
                            dtype=torch.float32)
    torch.testing.assert_close(mask, expected)
    # no sources at all: primitives only
    only = caps_applicability_mask(None, prims, actions, torch.tensor([0, 4, 1]))
    torch.testing.assert_close(only, torch.tensor([[1, 0, 0, 0, 0], [0, 0, 0, 0, 1],
                                                   [0, 1, 0, 0, 0]], dtype=torch.float32))


def _caps_worker(tmp_path, task, n_sources):
    sources = fake_sources(tmp_path, task, n_sources)
    cfg = Config(algo="caps", task=task, workers=1, seed=4, t_max=32)
    env = get_task(task).make()
    n = n_options(cfg, len(sources), env.action_space)
    seams = FakeSeams(cfg, env.observation_space, env.action_space, n_options=n)
    return CapsWorker(0, cfg, sources, seams), seams, n


def test_caps_on_grid_executes_the_chosen_option(tmp_path):
    worker, seams, n = _caps_worker(tmp_path, "grid-g", 3)
    assert n == 3 + 4 and worker.options.n == 7
    worker.losses.last = -1e9
    for _ in range(4):
        worker.rollout()
    sources = worker.sources
    for s, a, r, s2, term, o, m in seams.transitions:
        assert s.shape == (32, 53) and m.shape == (32, 7) and a.dtype == np.int64
        for t in range(32):
            want = sources[o[t]].greedy(s[t]) if o[t] < 3 else o[t] - 3  # greedy source | primitive
            assert a[t] == want
            assert m[t, o[t]] == 1 and m[t, 3 + a[t]] == 1  # the primitive of a always applies
    used = np.concatenate([b[5] for b in seams.transitions])
    assert len(set(used.tolist())) > 1  # ε = 1 before learning: several options were run
    assert seams.counters["env_steps"] == 128


def test_caps_on_pinball_executes_the_chosen_option(tmp_path):
    worker, seams, n = _caps_worker(tmp_path, "pinball-g", 2)
    assert n == 2 + 5
    obs = worker.obs
    for option in range(n):
        worker.options.option = option
        expected_gen = torch.Generator()
        expected_gen.set_state(worker.generator.get_state())
        action = worker.act()
        if option < 2:  # a continuous source samples from its Gaussian (then clipped)
            sample = load_source(worker.sources[option].path).act(obs, expected_gen)
            np.testing.assert_allclose(action, np.clip(sample, -1, 1), rtol=0, atol=1e-6)
        else:
            assert tuple(action) == PINBALL[option - 2]
    worker.rollout()
    (batch,) = seams.transitions
    a, o, m = batch[1], batch[5], batch[6]
    assert a.shape == (32, 2) and m.shape == (32, 7) and (np.abs(a) <= 1).all()
    prim = o >= 2
    np.testing.assert_array_equal(a[prim], np.array(PINBALL, np.float32)[o[prim] - 2])


def test_option_action_for_sources_and_primitives(tmp_path):
    (path,) = fake_sources(tmp_path, "grid-G1", 1)
    src = load_source(path)
    obs = get_task("grid-g").make().reset(seed=0)[0]
    assert option_action(0, obs, [src], [0, 1, 2, 3]) == src.greedy(obs)
    assert option_action(3, obs, [src], [0, 1, 2, 3]) == 2


def test_caps_end_to_end(tmp_path):
    cfg = Config(algo="caps", task="grid-g", workers=2, total_steps=12000, logdir=str(tmp_path),
                 run_name="caps", log_every=0.3, checkpoint_every=30.0, seed=2,
                 sources=fake_sources(tmp_path), learning_starts=200)
    assert train(cfg, quiet=True) == 0
    tags = scalars(tmp_path / "caps")
    want = {"charts/discounted_return", "charts/SPS", "ptf/option_switch_frequency",
            "option/q_loss", "ptf/epsilon"}
    assert want <= set(tags), want - set(tags)


def test_pace_waits_for_the_option_learner_and_gives_up_after_its_limit(tmp_path, monkeypatch):
    import workers.caps as caps_module

    worker, seams, _ = _caps_worker(tmp_path, "grid-g", 1)
    seams.counters.update(transitions_received=0, option_updates=0, env_steps=1000)
    worker.pace()  # within the slack: no wait
    assert worker.lag_offset == 0
    seams.counters.update(env_steps=5000)  # the learner has ingested nothing: 5000 > slack
    monkeypatch.setattr(caps_module, "PACE_MAX_WAIT_S", 0.05)
    worker.pace()  # waits 0.05 s, then accepts the lag as the new zero
    assert worker.lag_offset == 5000
    # learning: processed = min(received, learning_starts + updates / ratio)
    seams.counters.update(learning_start_episode=0, transitions_received=9000,
                          option_updates=3000)
    assert worker.processed() == worker.cfg.learning_starts + 3000
