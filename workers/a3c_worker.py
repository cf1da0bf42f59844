"""An A3C / PTF-A3C worker process (the paper's Algorithm 1, one thread of it).

Each rollout: copy the global actor and critic → act ``t_max`` steps with π (and, for PTF, run
the options' call-and-return) → n-step returns → A3C loss (+ the f(β,t)-weighted transfer loss,
sources evaluated once on the whole batch) → hand the gradients to the shared parameters and
step the shared Adam without a lock (Hogwild) → push the rollout's transitions to the option
learner → metrics to the supervisor.
"""
from __future__ import annotations

import numpy as np
import torch

from a3c_ptf.a3c import a3c_loss
from a3c_ptf.caps import option_action
from a3c_ptf.returns import n_step_returns
from a3c_ptf.transfer import f_time, transfer_time
from workers.common import RunContext
from workers.policy_worker import PolicyWorker
from workers.worker_kit import Rollout, run_worker


def run_a3c_worker(rank: int, ctx: RunContext, restart: int = 0) -> None:
    """Process entry point of an A3C / PTF-A3C worker."""
    run_worker(A3CWorker, rank, ctx, restart)


class A3CWorker(PolicyWorker):
    """One thread of Algorithm 1: t_max steps with π, then one Hogwild update."""

    #: Whether the sources act in this episode (``--execute-options``), and this worker's env
    #: steps in all and in such episodes (``executed_share``).
    executing = False
    steps_seen = executed_steps = 0

    def rollout_and_update(self) -> None:
        if self.executing:
            return self.executed_rollout()
        cfg, seams = self.cfg, self.seams
        seams.pull_parameters(self.actor, self.critic)
        if self.ptf:
            self.options.refresh()
        buf = Rollout()
        terminated = truncated = False
        next_obs, info = self.obs, {}
        for _ in range(cfg.t_max):
            action, next_obs, reward, terminated, truncated, info = self.step_with_policy()
            buf.add(obs=self.obs, actions=action, rewards=reward)
            self.episode.step(reward)
            if terminated or truncated:
                break
            self.obs = next_obs

        rewards = buf["rewards"]
        steps = len(rewards)
        finished = terminated or truncated
        act_np = np.asarray(buf["actions"])
        if self.ptf:
            # s_0 … s_T: s_1 … s_{T−1} are the rollout's own obs (each step's s′ is the next s)
            states = np.asarray(buf["obs"] + [next_obs], dtype=np.float32)
            obs_np = states[:-1]
            executed = self.executed_actions(act_np)
        else:
            obs_np = np.asarray(buf["obs"], dtype=np.float32)
        obs_t = torch.as_tensor(obs_np)
        act_t = torch.as_tensor(act_np)
        if terminated:
            bootstrap = 0.0
        else:  # t_max reached or truncated: bootstrap from V(s_T) (truncation is not an end)
            with torch.no_grad():
                bootstrap = float(self.critic(torch.as_tensor(
                    np.asarray(next_obs, dtype=np.float32)).unsqueeze(0))[0])
        returns = n_step_returns(torch.tensor(rewards, dtype=torch.float32), bootstrap, cfg.gamma)

        dist = self.actor(obs_t)
        values = self.critic(obs_t)
        log_probs = self.actor.log_prob(dist, self.scored_actions(act_t))
        entropies = self.actor.entropy(dist)
        policy_loss, value_loss, entropy = a3c_loss(log_probs, entropies, values, returns,
                                                    cfg.entropy_coef)
        loss = policy_loss + value_loss
        report = {"policy_loss": float(policy_loss.detach()), "value_loss": float(value_loss.detach()),
                  "entropy": float(entropy), **self.policy_report(dist)}
        transfer = None
        if self.ptf:  # the options of the rollout, played after it (they never steer π)
            played, transfer = self.play_with_transfer(states, executed, finished, dist, values,
                                                       obs_t)
            transfer.attach(dist, self.actor_params, report)
        if finished:
            self.finish_episode(info.get("is_success"))

        if not self.apply_update(loss, report, transfer):
            return
        counts = dict(env_steps=steps, episodes=int(finished), updates=1)
        if self.ptf:  # the counters move with the push, in one increment
            term = np.zeros(steps, np.float32)
            term[-1] = float(terminated)  # an A3C rollout ends at the latest with its episode
            self.push_transitions(obs_np, executed, rewards, states[1:], term, played.options,
                                  played.stacked, mask=played.mask, counts=counts)
        else:
            seams.add_counters(**counts)
        self.steps_seen += steps
        if cfg.execute_options:
            report["executed_share"] = self.executed_steps / self.steps_seen
        self.losses.add(report)
        self.losses.send_due(seams, self.rank)
        if finished:
            self.begin_episode()

    def begin_episode(self) -> None:
        """A fresh episode; with ``--execute-options P`` the sources act in it with probability
        P·f(t) (f of Eq. (7) on the run's clock)."""
        super().begin_episode()
        share = self.cfg.execute_options
        if share:
            t = transfer_time(self.cfg.transfer_clock, self.seams.counter, self.cfg.total_steps)
            self.executing = bool(self.rng.random() < share * f_time(t, self.cfg.f_decay))

    def executed_rollout(self) -> None:
        """``t_max`` steps in which the active option's source acts (call-and-return, Alg. 1
        l. 6 and 12, as Deep-CAPS executes it; the option "self" acts with π). The transitions
        train the option values only: π and V learn nothing from actions that were not π's,
        and the episode is not one of π's in the learning curve."""
        cfg, seams, options = self.cfg, self.seams, self.options
        seams.pull_parameters(self.actor, self.critic)  # the option "self" acts with π as it is now
        options.refresh()
        buf = Rollout()
        terminated = truncated = False
        n = len(self.sources)
        box = None if self.discrete else self.env.action_space
        for _ in range(cfg.t_max):
            o = options.option
            if o < n:
                action = option_action(o, self.obs, self.sources, [], None, box)
            else:
                action = self.sample(self.obs, self.rng)
            next_obs, reward, terminated, truncated, _ = self.env.step(
                action if self.discrete else np.clip(action, -1.0, 1.0))
            buf.add(obs=self.obs, actions=action, rewards=float(reward), next_obs=next_obs,
                    options=o)
            options.count_step()
            if terminated or truncated:
                break
            options.after_step(next_obs)
            self.obs = next_obs
        steps = len(buf["rewards"])
        finished = terminated or truncated
        obs_np = np.asarray(buf["obs"], dtype=np.float32)
        term = np.zeros(steps, np.float32)
        term[-1] = float(terminated)
        stacked = self.evaluate_sources(torch.as_tensor(obs_np))
        self.push_transitions(obs_np, np.asarray(buf["actions"]), buf["rewards"],
                              np.asarray(buf["next_obs"], dtype=np.float32), term,
                              np.asarray(buf["options"], np.int64), stacked, by_pi=False,
                              counts=dict(env_steps=steps, episodes=int(finished)))
        if cfg.imitate_executed:
            self.imitate_options(obs_np, np.asarray(buf["options"], np.int64), stacked)
        self.steps_seen += steps
        self.executed_steps += steps
        if finished:
            self.begin_episode()

    def imitate_options(self, obs_np: np.ndarray, options: np.ndarray, stacked) -> None:
        """``--imitate-executed``: one Hogwild step of π on λ·f(β_o, t)·L_H alone over an
        executed rollout's states, the active options' sources as the targets (the critic
        takes no step: the returns were not π's); the parameters are the rollout's pull."""
        obs_t = torch.as_tensor(obs_np)
        opt_t = torch.as_tensor(options)
        beta = self.options.active_beta(obs_t, opt_t)
        with torch.no_grad():
            values = self.critic(obs_t)
        transfer = self.transfer_term(self.active_sources(stacked, options), options, beta, obs_t,
                                      values)
        report: dict = {}
        transfer.attach(self.actor(obs_t), self.actor_params, report)
        self.apply_update(torch.zeros(()), report, transfer)
