"""PPO / PTF-PPO workers: the value loss by hand, the asynchronous minibatch loop whose
ratio moves across epochs, rollouts across episode ends, PTF-PPO's transfer term and
transitions, and short end-to-end runs."""
import copy

import gymnasium as gym
import numpy as np
import torch

from a3c_ptf.config import Config
from a3c_ptf.networks import OptionNetwork
from a3c_ptf.ppo import value_loss
from a3c_ptf.shared import copy_parameters_, hand_over_gradients
from tests.fakes import fake_sources  # noqa: F401  (test_caps imports it from here too)
from envs.tasks import get_task
from tests.tb import scalars
from workers.common import build_models
from workers.policy_worker import TransferTerm
from workers.driver import n_options
from workers.ppo_worker import PPOWorker
from workers.supervisor import train


class FakeSeams:
    """In-process seams: a 'global' actor/critic with a plain Adam, counters in a dict."""

    def __init__(self, config, observation_space, action_space, n_options=0, lr=None):
        self.actor, self.critic = build_models(config, observation_space, action_space)
        self.optimizer = torch.optim.Adam(list(self.actor.parameters()) +
                                          list(self.critic.parameters()), lr=lr or config.lr)
        self.counters = {"env_steps": 0, "episodes": 0, "updates": 0,
                         "learning_start_episode": -1}
        self.sent, self.transitions, self.pushes = [], [], 0
        self.option_net = OptionNetwork(observation_space.shape[0], n_options) if n_options else None
        self.stop = False

    def pull_parameters(self, actor, critic):
        copy_parameters_(actor, self.actor)
        copy_parameters_(critic, self.critic)

    def push_gradients(self, actor, critic):
        hand_over_gradients(actor, self.actor)
        hand_over_gradients(critic, self.critic)
        self.optimizer.step()
        self.pushes += 1

    def push_transitions(self, batch, **counts):
        self.transitions.append(batch)
        self.add_counters(**counts)
        return True

    def option_version(self):
        return 0

    def pull_option_network(self, net):
        net.load_state_dict(self.option_net.state_dict())
        return 0

    def counter(self, name):
        return self.counters[name]

    def add_counters(self, **amounts):
        for k, v in amounts.items():
            self.counters[k] += v

    def send(self, message):
        self.sent.append(message)

    def should_stop(self):
        return self.stop

    def request_stop(self):
        self.stop = True


def _worker(algo="ppo", sources=(), lr=None, **kw):
    cfg = Config(algo=algo, task="grid-g", workers=1, seed=5, **kw)
    env = get_task("grid-g").make()
    seams = FakeSeams(cfg, env.observation_space, env.action_space,
                      n_options=n_options(cfg, len(sources), env.action_space), lr=lr)
    return PPOWorker(0, cfg, list(sources), seams), seams


def test_value_loss_by_hand():
    # (R − V) = [1, −2] → squares [1, 4] → mean 2.5 → × 0.5 = 1.25
    v = torch.tensor([1.0, 3.0], requires_grad=True)
    loss = value_loss(v, torch.tensor([2.0, 1.0]), 0.5)
    torch.testing.assert_close(loss, torch.tensor(1.25))
    loss.backward()  # ∂/∂V = −0.5·2·(R − V)/2 = [−0.5, 1.0]
    torch.testing.assert_close(v.grad, torch.tensor([-0.5, 1.0]))


def test_minibatch_loop_moves_the_ratio_across_epochs_and_clips():
    """The authors' code refreshed π_old before each step, so its ratio was always 1: not here."""
    worker, seams = _worker(epochs=10, minibatches=2, rollout_steps=16, lr=1e-2)
    gen = torch.Generator().manual_seed(0)
    obs = torch.zeros(16, 53)
    obs[torch.arange(16), torch.randint(0, 24, (16,), generator=gen)] = 1.0
    obs[torch.arange(16), 24 + torch.randint(0, 21, (16,), generator=gen)] = 1.0
    ro = {"obs": obs, "actions": torch.randint(0, 4, (16,), generator=gen),
          "rewards": torch.randn(16, generator=gen), "next_obs": obs.roll(1, 0),
          "terminated": torch.zeros(16, dtype=torch.bool),
          "ends": torch.zeros(16, dtype=torch.bool), "finished": 0}
    seams.pull_parameters(worker.actor, worker.critic)
    before = copy.deepcopy(seams.actor.state_dict())
    reports = worker.update(ro)
    assert len(reports) == 10 * 2 and seams.pushes == 20
    # First minibatch: the local copy is still π_old → ratio exactly 1.
    assert reports[0]["approx_kl"] < 1e-7 and reports[0]["clipfrac"] == 0.0
    # Later minibatches see the pushed-and-pulled policy: the ratio moved, and it got clipped.
    assert all(r["approx_kl"] > 0 for r in reports[1:])
    assert max(r["clipfrac"] for r in reports[-4:]) > 0
    # The local copy is the shared one after each step.
    for (k, v), p in zip(seams.actor.state_dict().items(), worker.actor.parameters()):
        torch.testing.assert_close(v, p.detach())
    assert any(not torch.equal(before[k], v) for k, v in seams.actor.state_dict().items())


def test_rollout_spans_episodes_and_keeps_the_real_final_observation():
    worker, seams = _worker(rollout_steps=8, epochs=1, minibatches=1)
    # A 3-step time limit: truncations at steps 2 and 5 of the rollout, never a termination.
    worker.env = gym.make("ptf/GridWorld-v0", layout="W", goal=(5, 17), start=(15, 9),
                          max_episode_steps=3)
    worker.obs, _ = worker.env.reset(seed=0)
    ro = worker.collect()
    assert ro["ends"].tolist() == [False, False, True, False, False, True, False, False]
    assert not ro["terminated"].any() and ro["finished"] == 2
    # After a truncation the next row starts from the reset state, and the truncated row's
    # next_obs is the real last state (what the bootstrap V(s′) must be evaluated on).
    for t in (0, 1, 3, 4, 6):
        torch.testing.assert_close(ro["next_obs"][t], ro["obs"][t + 1])
    torch.testing.assert_close(ro["obs"][3], ro["obs"][0])  # reset to the fixed start (15, 9)
    torch.testing.assert_close(ro["obs"][6], ro["obs"][0])
    assert not torch.equal(ro["next_obs"][2], ro["obs"][3]) or not torch.equal(
        ro["next_obs"][5], ro["obs"][6])  # the agent moved in 3 steps at least once
    episodes = [m for m in seams.sent if m["kind"] == "episode"]
    assert [m["length"] for m in episodes] == [3, 3]
    assert set(episodes[0]) == {"kind", "who", "discounted_return", "return", "length", "success"}


def test_ptf_ppo_adds_the_transfer_term_and_pushes_per_step_transitions(tmp_path):
    sources = fake_sources(tmp_path)
    worker, seams = _worker("ptf-ppo", sources, rollout_steps=40, epochs=2, minibatches=4)
    worker.env = gym.make("ptf/GridWorld-v0", layout="W", goal=(5, 17), start=(15, 9),
                          max_episode_steps=15)
    worker.obs, _ = worker.env.reset(seed=0)
    worker.options.begin_episode(worker.obs)
    worker.losses.last = -1e9  # report at once
    worker.rollout_and_update()
    assert seams.counters == {"env_steps": 40, "episodes": 2, "updates": 8,
                              "learning_start_episode": -1}
    (batch,) = seams.transitions
    s, a, r, s2, term, o, m = batch
    assert s.shape == (40, 53) and a.shape == (40,) and term.shape == (40,) and m.shape == (40, 2)
    assert a.dtype == np.int64 and m.dtype == np.float32 and o.dtype == np.int64
    assert (m[np.arange(40), o] == 1).all()
    (losses,) = [x for x in seams.sent if x["kind"] == "losses"]
    assert {"transfer_loss", "f", "beta", "approx_kl", "clipfrac", "policy_loss",
            "value_loss", "entropy", "epsilon"} <= set(losses)
    assert losses["transfer_loss"] > 0
    episodes = [x for x in seams.sent if x["kind"] == "episode"]
    assert len(episodes) == 2 and {"switches", "option_steps"} <= set(episodes[0])


def test_mask_active_selected_trains_no_option_whose_source_did_not_select_a(tmp_path):
    # Alg. 2 l. 3 read literally: the active option is no exception to the applicability mask.
    sources = fake_sources(tmp_path)
    worker, seams = _worker("ptf-ppo", sources, rollout_steps=40, epochs=1, minibatches=1,
                            mask_active="selected")
    worker.env = gym.make("ptf/GridWorld-v0", layout="W", goal=(5, 17), start=(15, 9),
                          max_episode_steps=15)
    worker.obs, _ = worker.env.reset(seed=0)
    worker.options.begin_episode(worker.obs)
    worker.rollout_and_update()
    (batch,) = seams.transitions
    s, a, r, s2, term, o, m = batch
    greedy = np.array([[source.greedy(x) for source in worker.sources] for x in s])
    np.testing.assert_array_equal(m, (greedy == a[:, None]).astype(np.float32))
    assert (m[np.arange(40), o] == 0).any()  # the exception would have set these


def test_the_self_option_imitates_nothing_and_learns_from_every_transition(tmp_path):
    # --self-option: option n is π itself (its mask column is all ones, its steps unweighted).
    sources = fake_sources(tmp_path)
    worker, seams = _worker("ptf-ppo", sources, rollout_steps=40, epochs=1, minibatches=1,
                            self_option=True)
    assert worker.options.n == len(sources) + 1
    worker.env = gym.make("ptf/GridWorld-v0", layout="W", goal=(5, 17), start=(15, 9),
                          max_episode_steps=15)
    worker.obs, _ = worker.env.reset(seed=0)
    options = np.array([0, 2, 1, 2])
    beta = np.zeros(4, np.float32)
    obs = torch.zeros(4, 53)
    stacked = worker.evaluate_sources(obs)
    source = worker.active_sources(stacked, options)
    np.testing.assert_array_equal(source[0], stacked[0].numpy()[range(4), [0, 1, 1, 1]])
    term = worker.transfer_term(source, options, beta, obs, torch.zeros(4))
    plain = TransferTerm(worker.cfg, seams.counter, source, beta, 1.0)
    np.testing.assert_allclose(term.weights, plain.weights * [1, 0, 1, 0])
    worker.options.begin_episode(worker.obs)
    worker.rollout_and_update()
    (batch,) = seams.transitions
    o, m = batch[5], batch[6]
    assert m.shape == (40, 3) and (m[:, 2] == 1).all() and (m[np.arange(40), o] == 1).all()


def _run(tmp_path, algo, **kw):
    cfg = Config(algo=algo, task="grid-g", workers=2, total_steps=3000, logdir=str(tmp_path),
                 run_name=algo, log_every=0.3, checkpoint_every=30.0, seed=2,
                 rollout_steps=256, **kw)
    assert train(cfg, quiet=True) == 0
    return scalars(tmp_path / algo)


def test_ppo_end_to_end(tmp_path):
    tags = _run(tmp_path, "ppo")
    want = {"charts/discounted_return", "charts/SPS", "losses/approx_kl", "losses/clipfrac",
            "losses/policy_loss", "losses/value_loss", "losses/entropy"}
    assert want <= set(tags), want - set(tags)


def test_ptf_ppo_end_to_end(tmp_path):
    tags = _run(tmp_path, "ptf-ppo", sources=fake_sources(tmp_path), learning_starts=200)
    want = {"charts/discounted_return", "charts/SPS", "losses/transfer_loss", "ptf/f",
            "ptf/beta", "losses/approx_kl", "option/q_loss"}
    assert want <= set(tags), want - set(tags)
