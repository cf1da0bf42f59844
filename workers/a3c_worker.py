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
from a3c_ptf.returns import n_step_returns
from workers.common import RunContext
from workers.policy_worker import PolicyWorker
from workers.worker_kit import Rollout, run_worker


def run_a3c_worker(rank: int, ctx: RunContext, restart: int = 0) -> None:
    """Process entry point of an A3C / PTF-A3C worker."""
    run_worker(A3CWorker, rank, ctx, restart)


class A3CWorker(PolicyWorker):
    """One thread of Algorithm 1: t_max steps with π, then one Hogwild update."""

    def rollout_and_update(self) -> None:
        cfg, seams = self.cfg, self.seams
        seams.pull_parameters(self.actor, self.critic)
        if self.ptf:
            self.options.refresh()
        buf = Rollout()
        terminated = truncated = False
        next_obs, info = self.obs, {}
        for _ in range(cfg.t_max):
            action, next_obs, reward, terminated, truncated, info = self.step_with_policy()
            buf.add(obs=self.obs, actions=action, rewards=reward, next_obs=next_obs)
            self.episode.step(reward)
            if terminated or truncated:
                break
            self.obs = next_obs

        rewards = buf["rewards"]
        steps = len(rewards)
        finished = terminated or truncated
        obs_np = np.asarray(buf["obs"], dtype=np.float32)
        if self.ptf:  # the options of the rollout, played after it (they never steer π)
            states = np.concatenate([obs_np[:1], np.asarray(buf["next_obs"], dtype=np.float32)])
            opt_np, beta_np = self.options.play_rollout(states, finished)
        if finished:
            self.finish_episode(info.get("is_success"))
        obs_t = torch.as_tensor(obs_np)
        act_np = np.asarray(buf["actions"])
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
        if self.ptf:
            stacked = self.evaluate_sources(obs_t)
            transfer = self.transfer_term(stacked, opt_np, beta_np, obs_t, values,
                                          self.options.rollout_q)
            loss = transfer.add_to(loss, dist, self.actor_params, report)

        if not self.apply_update(loss, report, transfer):
            return
        seams.add_counters(env_steps=steps, episodes=int(finished), updates=1)
        if self.ptf:
            term = np.zeros(steps, np.float32)
            term[-1] = float(terminated)  # an A3C rollout ends at the latest with its episode
            self.push_transitions(obs_np, act_np, rewards, states[1:], term, opt_np, stacked)
        self.losses.add(report)
        self.losses.send_due(seams, self.rank)
        if finished:
            self.begin_episode()
