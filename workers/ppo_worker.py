"""A PPO / PTF-PPO worker process (Schulman et al. 2017): asynchronous PPO-clip on the A3C workers' seams.

Each rollout: copy the global actor and critic — this snapshot is π_old → act ``rollout_steps``
steps with π, across episode ends (PTF-PPO: the options' call-and-return runs alongside) → GAE
from the snapshot's critic → ``epochs`` × ``minibatches`` steps of the clipped objective + value
loss + entropy bonus (PTF-PPO: + λ·f(β_o,t)·H(π_o‖π), with the sources and β evaluated once on
the whole rollout). Each minibatch step hands its gradients to the shared parameters, steps the
shared Adam (Hogwild), then pulls the shared parameters back into the local copy, so the next
minibatch's π/π_old is that of the updated policy (never identically 1, unlike the authors' code)
→ push the rollout's transitions to the option learner → metrics to the supervisor.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from a3c_ptf.ppo import minibatches, ppo_loss, value_loss as ppo_value_loss
from a3c_ptf.returns import gae
from workers.common import RunContext
from workers.policy_worker import PolicyWorker
from workers.worker_kit import Rollout, run_worker

#: Weight of the value loss 0.5·mean((R − V)²) (CleanRL's 0.5; with a separate critic under
#: Adam and its own gradient clip it changes little).
VALUE_COEF = 0.5


def run_ppo_worker(rank: int, ctx: RunContext, restart: int = 0) -> None:
    """Process entry point of a PPO / PTF-PPO worker."""
    run_worker(PPOWorker, rank, ctx, restart)


class PPOWorker(PolicyWorker):
    """Asynchronous PPO-clip on the A3C workers' env, models, episode messages and seams."""

    def __init__(self, rank: int, config, source_paths, seams, restart: int = 0):
        super().__init__(rank, config, source_paths, seams, restart)
        self.minibatch_size = max(1, math.ceil(config.rollout_steps / config.minibatches))

    # ------------------------------------------------------------------------------------
    def collect(self) -> dict:
        """``rollout_steps`` steps with the local π; episodes that end are reported and reset."""
        cfg = self.cfg
        buf = Rollout()
        finished = 0
        for t in range(cfg.rollout_steps):
            if self.ptf and t % cfg.t_max == 0:  # as fresh an option network as PTF-A3C's
                self.options.refresh()
            action, next_obs, reward, terminated, truncated, info = self.step_with_policy()
            buf.add(obs=self.obs, actions=action, rewards=reward, next_obs=next_obs,
                    terminated=terminated, ends=terminated or truncated)
            self.episode.step(reward)
            if self.ptf:
                buf.add(options=self.options.option)
                self.options.count_step()
                if not (terminated or truncated):
                    self.options.after_step(next_obs)
            if terminated or truncated:
                self.finish_episode(info.get("is_success"))
                finished += 1
                self.begin_episode()
            else:
                self.obs = next_obs
        out = {"obs": torch.as_tensor(np.asarray(buf["obs"], dtype=np.float32)),
               "actions": torch.as_tensor(np.asarray(buf["actions"])),
               "rewards": torch.tensor(buf["rewards"], dtype=torch.float32),
               "next_obs": torch.as_tensor(np.asarray(buf["next_obs"], dtype=np.float32)),
               "terminated": torch.tensor(buf["terminated"], dtype=torch.bool),
               "ends": torch.tensor(buf["ends"], dtype=torch.bool),
               "finished": finished}
        if self.ptf:
            out["options"] = torch.as_tensor(buf["options"], dtype=torch.long)
        return out

    def rollout_and_update(self) -> None:
        cfg, seams = self.cfg, self.seams
        seams.pull_parameters(self.actor, self.critic)
        ro = self.collect()
        reports = self.update(ro)
        if reports is None:  # non-finite loss: the run is being stopped
            return
        seams.add_counters(env_steps=ro["obs"].shape[0], episodes=ro["finished"],
                           updates=len(reports))
        if self.ptf:
            self.push_transitions(ro["obs"], ro["actions"], ro["rewards"], ro["next_obs"],
                                  ro["terminated"], ro["options"], ro["stacked"])
        for r in reports:
            self.losses.add(r)
        self.losses.send_due(seams, self.rank)

    def update(self, ro: dict) -> list[dict] | None:
        """GAE, then ``epochs`` × ``minibatches`` clipped steps; one report per step (None: non-finite)."""
        cfg, seams = self.cfg, self.seams
        obs, actions = ro["obs"], ro["actions"]
        with torch.no_grad():  # π_old and V of the snapshot the rollout was collected with
            scored = self.scored_actions(actions)
            old_log_probs = self.actor.log_prob(self.actor(obs), scored)
            values = self.critic(obs)
            next_values = self.critic(ro["next_obs"])  # a truncated step bootstraps from V(s′)
        advantages, returns = gae(ro["rewards"], values, next_values, ro["terminated"], ro["ends"],
                                  cfg.gamma, cfg.gae_lambda)
        transfer = None
        if self.ptf:  # sources and β once per rollout, indexed per minibatch
            options = ro["options"]
            ro["stacked"] = stacked = self.evaluate_sources(obs)
            transfer = self.transfer_term(self.active_sources(stacked, options), options,
                                          self.options.active_beta(obs, options), obs, values)

        reports = []
        for _ in range(cfg.epochs):
            for idx in minibatches(obs.shape[0], self.minibatch_size, self.generator):
                dist = self.actor(obs[idx])
                policy_loss, entropy, approx_kl, clipfrac = ppo_loss(
                    self.actor.log_prob(dist, scored[idx]), old_log_probs[idx], advantages[idx],
                    self.actor.entropy(dist), cfg.clip, cfg.ppo_entropy_coef)
                v_loss = ppo_value_loss(self.critic(obs[idx]), returns[idx], VALUE_COEF)
                loss = policy_loss + v_loss
                report = {"policy_loss": float(policy_loss.detach()),
                          "value_loss": float(v_loss.detach()), "entropy": float(entropy),
                          "approx_kl": float(approx_kl), "clipfrac": float(clipfrac),
                          **self.policy_report(dist)}
                if transfer is not None:
                    transfer.attach(dist, self.actor_params, report, idx)
                if not self.apply_update(loss, report, transfer):
                    return None
                # The shared Adam moved θ: continue from it, so the next ratio is of the new π.
                seams.pull_parameters(self.actor, self.critic)
                reports.append(report)
        return reports
