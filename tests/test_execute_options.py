"""``--execute-options``: episodes in which the active option's source acts (H14)."""
import copy

import gymnasium as gym
import numpy as np
import pytest
import torch

from a3c_ptf.config import Config
from a3c_ptf.contract import Kind
from envs.tasks import get_task
from tests.fakes import fake_sources
from tests.test_ppo import FakeSeams
from workers.a3c_worker import A3CWorker
from workers.driver import n_options


def _worker(sources, **kw):
    cfg = Config(algo="ptf-a3c", task="grid-g", workers=1, seed=5, t_max=8, **kw)
    env = get_task("grid-g").make()
    seams = FakeSeams(cfg, env.observation_space, env.action_space,
                      n_options=n_options(cfg, len(sources), env.action_space))
    worker = A3CWorker(0, cfg, list(sources), seams)
    # a short episode on a small room, so one test sees the episode end
    worker.env = gym.make("ptf/GridWorld-v0", layout="W", goal=(5, 17), start=(15, 9),
                          max_episode_steps=12)
    worker.obs, _ = worker.env.reset(seed=0)
    worker.options.begin_episode(worker.obs)
    return worker, seams


def test_an_executed_rollout_acts_with_the_sources_and_trains_only_the_options(tmp_path):
    worker, seams = _worker(fake_sources(tmp_path), execute_options=1.0)
    before = copy.deepcopy(seams.actor.state_dict())
    worker.executing = True
    worker.rollout_and_update()
    worker.rollout_and_update()  # steps 9–12: the episode ends by truncation at 12
    assert seams.pushes == 0  # no A3C update from actions that were not π's
    for name, value in seams.actor.state_dict().items():
        torch.testing.assert_close(value, before[name])
    assert [len(b[0]) for b in seams.transitions] == [8, 4]
    s, a, o, m = (np.concatenate([b[i] for b in seams.transitions]) for i in (0, 1, 5, 6))
    # each step's action is its active source's greedy one (Deep-CAPS's discrete execution)
    greedy = np.array([[src.greedy(x) for src in worker.sources] for x in s])
    np.testing.assert_array_equal(a, greedy[np.arange(12), o])
    assert (m[np.arange(12), o] == 1).all()
    assert seams.counters["env_steps"] == 12 and seams.counters["updates"] == 0
    assert seams.counters["episodes"] == 1
    assert not [x for x in seams.sent if x["kind"] == Kind.EPISODE]  # not one of π's episodes
    assert worker.executed_steps == worker.steps_seen == 12


def test_with_the_self_option_it_is_applicable_only_to_the_steps_it_was_active(tmp_path):
    worker, seams = _worker(fake_sources(tmp_path), execute_options=1.0, self_option=True)
    worker.executing = True
    for option in (2, 0):  # "self", then a source, for a whole rollout each (β is ignored)
        worker.options.option = option
        worker.options.after_step = lambda obs, o=option: o
        worker.rollout_and_update()
    assert seams.pushes == 0
    (o1, m1), (o2, m2) = ((b[5], b[6]) for b in seams.transitions)
    assert (o1 == 2).all() and (m1[:, 2] == 1).all()
    assert (o2 == 0).all() and (m2[:, 2] == 0).all() and (m2[:, 0] == 1).all()


def test_pi_rollouts_report_the_executed_share_and_the_draw_follows_f(tmp_path):
    worker, seams = _worker(fake_sources(tmp_path), execute_options=1.0)
    worker.executed_steps, worker.steps_seen = 24, 24
    worker.rollout_and_update()  # π acts: one update, 8 more steps of π's
    assert seams.pushes == 1
    assert worker.losses.sums["executed_share"] == pytest.approx(24 / 32)
    # f(t) = (1 + tanh(3 − 0.001 t))/2: 0.9975 at the start, 0.0025 after 6,000 episodes
    draws = []
    for episodes in (0, 6000):
        seams.counters["episodes"] = episodes
        for _ in range(200):
            worker.begin_episode()
            draws.append(worker.executing)
    assert sum(draws[:200]) >= 195 and sum(draws[200:]) <= 3


def test_without_the_flag_no_episode_is_executed(tmp_path):
    worker, seams = _worker(fake_sources(tmp_path))
    for _ in range(20):
        worker.begin_episode()
        assert not worker.executing
    worker.rollout_and_update()
    assert seams.pushes == 1 and "executed_share" not in worker.losses.sums


def test_imitating_the_executed_options_moves_the_actor_toward_them_and_not_the_critic(tmp_path):
    worker, seams = _worker(fake_sources(tmp_path), execute_options=1.0, imitate_executed=True,
                            transfer_weight="time")
    critic_before = copy.deepcopy(seams.critic.state_dict())
    worker.options.option = 1
    worker.options.after_step = lambda obs: 1  # source 1 acts on every step
    obs = torch.as_tensor(np.asarray([worker.obs], np.float32))
    target = worker.sources[1].dist_params(obs)[0]
    def cross_entropy():
        with torch.no_grad():
            logits = seams.actor(obs).logits
        return float(-(target * torch.log_softmax(logits, -1)).sum())
    before = cross_entropy()
    worker.executing = True
    worker.rollout_and_update()
    assert seams.pushes == 1  # one step of π, on L_H alone
    for name, value in seams.critic.state_dict().items():
        torch.testing.assert_close(value, critic_before[name])
    assert cross_entropy() < before  # π moved toward the source that acted


def test_an_imitation_step_after_pis_own_updates_still_leaves_the_critic_alone(tmp_path):
    worker, seams = _worker(fake_sources(tmp_path), execute_options=1.0, imitate_executed=True,
                            transfer_weight="time")
    for _ in range(2):  # π's own updates: from the second on, its gradients are kept in a buffer
        worker.rollout_and_update()
    assert worker.kept_gradients is not None and worker.kept_gradients.bound()
    critic_before = copy.deepcopy(seams.critic.state_dict())
    steps_before = seams.optimizer.state[next(seams.critic.parameters())]["step"].clone()
    worker.executing = True
    worker.rollout_and_update()
    assert seams.pushes == 3
    for name, value in seams.critic.state_dict().items():
        torch.testing.assert_close(value, critic_before[name])
    assert torch.equal(seams.optimizer.state[next(seams.critic.parameters())]["step"],
                       steps_before)  # no Adam step on a zero gradient


def test_imitate_executed_needs_the_absolute_scale_and_executed_episodes():
    with pytest.raises(ValueError, match="--imitate-executed needs --execute-options > 0"):
        Config(task="grid-g", imitate_executed=True).validate()
    with pytest.raises(ValueError, match="absolute"):
        Config(task="grid-g", imitate_executed=True, execute_options=0.5,
               transfer_scale="relative").validate()
