"""A Deep-CAPS worker process (the paper's Sec. 5 baseline): the agent executes the options it chooses.

Options = the source policies + the primitive policies (``a3c_ptf.caps``). Each rollout of
``t_max`` steps (across episode ends): refresh the option network → the active option picks the
action (discrete source: greedy; continuous source: a Gaussian sample; primitive: its fixed
action) → call-and-return on β(s′, o) with the ε-greedy policy over options → push the steps'
``(s, a, r, s′, terminated, o, m)`` to the central option learner, which learns the option values
and terminations as in PTF (Eq. (3), Alg. 2, Eq. (5)). No policy network of its own: nothing is pushed to the shared
actor and critic (they stay as the supervisor created them).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from a3c_ptf.call_and_return import SourceStack, build_call_and_return, transition_batch
from a3c_ptf.caps import caps_applicability_mask, option_action, primitive_actions
from a3c_ptf.contract import Counter
from a3c_ptf.sources import load_source
from workers.common import RunContext, obs_dim
from workers.worker_kit import Rollout, Worker, episode_message, run_worker

#: Pacing (see CapsWorker.pace): env steps the workers may run ahead of what the option learner
#: has ingested and updated on, and the longest a worker waits before it accepts the lag.
PACE_SLACK = 2000
PACE_MAX_WAIT_S = 10.0


def run_caps(rank: int, ctx: RunContext, restart: int = 0) -> None:
    """Process entry point of a Deep-CAPS worker."""
    run_worker(CapsWorker, rank, ctx, restart)


class CapsWorker(Worker):
    """One Deep-CAPS actor: executes the options, feeds the option learner."""

    def __init__(self, rank: int, config, source_paths, seams, restart: int = 0):
        super().__init__(rank, config, seams, restart)
        self.discrete = hasattr(self.env.action_space, "n")
        self.sources = [load_source(p, self.env) for p in source_paths]
        self.evaluate_sources = SourceStack(self.sources, self.cfg.source_std_ceiling)
        self.primitives = primitive_actions(self.env.action_space)
        self.options = build_call_and_return(config, obs_dim(self.env.observation_space),
                                             len(self.sources) + len(self.primitives), seams,
                                             self.rng)
        self.options.begin_episode(self.obs)
        self.lag_offset = 0.0

    def rollout_and_update(self) -> None:
        """One turn of the worker's loop (``Worker.run``, ``--serial``): keep pace, then act."""
        self.pace()
        self.rollout()

    def processed(self) -> float:
        """Env steps the option learner has caught up with: ingested, and updated on at its ratio."""
        seams, cfg = self.seams, self.cfg
        received = seams.counter(Counter.TRANSITIONS_RECEIVED)
        if seams.counter(Counter.LEARNING_START_EPISODE) < 0 or cfg.option_update_ratio <= 0:
            return received
        return min(received, cfg.learning_starts +
                   seams.counter(Counter.OPTION_UPDATES) / cfg.option_update_ratio)

    def pace(self) -> None:
        """Wait while the env steps run more than PACE_SLACK ahead of the option learner.

        Deep-CAPS learns only in the option learner (one update per transition, like the
        DQN-style original): workers that outran it would spend the step budget on ε-greedy
        steps it never learned from. The wait is bounded; after a timeout (a learner that died
        and restarted with fresh counts) the worker accepts the current lag as the new zero.
        """
        deadline = time.monotonic() + PACE_MAX_WAIT_S
        while self.lag() > PACE_SLACK and not self.seams.should_stop():
            if time.monotonic() > deadline:
                self.lag_offset += self.lag()
                return
            time.sleep(0.002)

    def lag(self) -> float:
        return self.seams.counter(Counter.ENV_STEPS) - self.processed() - self.lag_offset

    def act(self) -> int | np.ndarray:
        """The active option's action at the current observation (what the env receives)."""
        return option_action(self.options.option, self.obs, self.sources, self.primitives,
                             self.generator, None if self.discrete else self.env.action_space)

    def rollout(self) -> None:
        """``t_max`` executed steps, then one transition batch to the option learner."""
        cfg, seams = self.cfg, self.seams
        self.options.refresh()
        buf = Rollout()
        finished = 0
        for _ in range(cfg.t_max):
            action = self.act()
            next_obs, reward, terminated, truncated, info = self.env.step(action)
            reward = float(reward)
            buf.add(obs=self.obs, actions=action, rewards=reward, next_obs=next_obs,
                    terminated=float(terminated), options=self.options.option)
            self.episode.step(reward)
            self.options.count_step()
            if terminated or truncated:
                self.seams.send(episode_message(self.rank, self.episode, info.get("is_success"),
                                                self.options))
                finished += 1
                self.obs, _ = self.env.reset()
                self.episode.reset()
                self.options.begin_episode(self.obs)
            else:
                self.options.after_step(next_obs)
                self.obs = next_obs

        obs_t = torch.as_tensor(np.asarray(buf["obs"], dtype=np.float32))
        act_t = torch.as_tensor(np.asarray(buf["actions"],
                                           dtype=np.int64 if self.discrete else np.float32))
        opt_t = torch.as_tensor(buf["options"], dtype=torch.long)
        stacked = self.evaluate_sources(obs_t) if self.sources else None
        mask = caps_applicability_mask(stacked, self.primitives, act_t, opt_t, cfg.mask_k)
        seams.push_transitions(transition_batch(obs_t, act_t, buf["rewards"], buf["next_obs"],
                                                buf["terminated"], opt_t, mask))
        seams.add_counters(env_steps=len(buf["rewards"]), episodes=finished)
        self.losses.add({"epsilon": self.options.epsilon})
        self.losses.send_due(seams, self.rank)
