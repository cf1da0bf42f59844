"""An A3C / PTF-A3C actor worker process (the paper's Alg. 1, one thread of it).

Each rollout: copy the global actor and critic → act ``t_max`` steps with π (and, for PTF, run
the options' call-and-return) → n-step returns → A3C loss (+ the f(β,t)-weighted transfer loss,
sources evaluated once on the whole batch) → hand the gradients to the shared parameters and
step the shared Adam without a lock (Hogwild) → push the rollout's transitions to the option
learner → metrics to the supervisor.
"""
from __future__ import annotations

import signal
import time
import traceback

import numpy as np
import torch

from a3c_ptf.a3c import a3c_loss, clip_grad_norm
from a3c_ptf.call_and_return import (SourceStack, active_source_params, applicability_mask,
                                     build_call_and_return, transition_batch)
from a3c_ptf.returns import n_step_returns
from a3c_ptf.sources import load_source
from a3c_ptf.transfer import (apply_transfer_gradient, f_time, transfer_gradients, transfer_loss,
                              transfer_time, transfer_weight)
from workers.common import RunContext, build_models, make_env, worker_seed
from workers.seams import LocalSeams

#: Seconds between the loss summaries a worker sends to the supervisor.
REPORT_EVERY = 1.0


class EpisodeTracker:
    """Per-episode statistics: discounted (the paper's y-axis) and plain return, length, success."""

    def __init__(self, gamma: float):
        self.gamma = gamma
        self.reset()

    def reset(self) -> None:
        self.discounted = 0.0
        self.undiscounted = 0.0
        self.length = 0
        self._discount = 1.0

    def step(self, reward: float) -> None:
        self.discounted += self._discount * reward
        self.undiscounted += reward
        self._discount *= self.gamma
        self.length += 1


class LossAverager:
    """Sums the scalars of several updates so a worker reports their means once a second."""

    def __init__(self):
        self.sums: dict[str, float] = {}
        self.count = 0
        self.last = time.monotonic()

    def add(self, values: dict[str, float]) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + v
        self.count += 1

    def send_due(self, seams, who, force: bool = False) -> None:
        """The means to the supervisor, once a second (``force``: now — the last ones of a run)."""
        if self.count == 0 or (not force and time.monotonic() - self.last < REPORT_EVERY):
            return
        out = {k: v / self.count for k, v in self.sums.items()}
        self.sums, self.count, self.last = {}, 0, time.monotonic()
        seams.send({"kind": "losses", "who": who, **out})


def episode_message(who, episode: EpisodeTracker, success: bool | None, options=None) -> dict:
    """A finished episode's statistics for the supervisor; ``success`` None = unknown."""
    msg = {"kind": "episode", "who": who, "discounted_return": episode.discounted,
           "return": episode.undiscounted, "length": episode.length}
    if success is not None:
        msg["success"] = float(success)
    if options is not None:
        msg["switches"] = options.episode_switches
        msg["option_steps"] = options.episode_option_steps.tolist()
    return msg


def run_worker(worker_class, rank: int, ctx: RunContext, restart: int = 0) -> None:
    """Every worker kind's process body: run until the step budget is spent or ``stop`` is set."""
    torch.set_num_threads(1)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the supervisor's to handle
    torch.distributions.Distribution.set_default_validate_args(False)
    try:
        worker_class(rank, ctx.config, ctx.source_paths, LocalSeams(ctx), restart).run()
    except KeyboardInterrupt:
        pass
    except Exception as e:  # a child's crash must reach the supervisor as one clear message
        ctx.metrics.put({"kind": "error", "who": f"worker {rank}", "error": f"{type(e).__name__}: {e}",
                         "traceback": traceback.format_exc()})
        raise


def run_actor(rank: int, ctx: RunContext, restart: int = 0) -> None:
    """Process entry point of an A3C / PTF-A3C worker."""
    run_worker(ActorWorker, rank, ctx, restart)


class ActorWorker:
    def __init__(self, rank: int, config, source_paths, seams, restart: int = 0):
        self.rank, self.cfg, self.seams = rank, config, seams
        seed = worker_seed(self.cfg, rank, restart)
        torch.manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self.generator = torch.Generator().manual_seed(seed)
        self.env = make_env(self.cfg)
        self.env.action_space.seed(seed)
        self.obs, _ = self.env.reset(seed=seed)
        self.actor, self.critic = build_models(self.cfg, self.env.observation_space,
                                               self.env.action_space)
        self.discrete = self.actor.discrete
        self.sample = self.actor.numpy_sampler()  # reads the local actor's parameters live
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.params = self.actor_params + self.critic_params
        self.episode = EpisodeTracker(self.cfg.gamma)
        self.losses = LossAverager()
        self.ptf = self.cfg.algo in ("ptf-a3c", "ptf-ppo")
        if self.ptf:
            self.sources = [load_source(p, self.env) for p in source_paths]
            self.evaluate_sources = SourceStack(self.sources)
            self.options = build_call_and_return(self.cfg, self.obs.shape[0], len(self.sources),
                                                 seams, self.rng)
            self.options.begin_episode(self.obs)

    # ------------------------------------------------------------------------------------
    def run(self) -> None:
        while not self.seams.should_stop():
            self.rollout_and_update()
        self.losses.send_due(self.seams, self.rank, force=True)  # a short run's too

    def rollout_and_update(self) -> None:
        cfg, seams = self.cfg, self.seams
        seams.pull_parameters(self.actor, self.critic)
        if self.ptf:
            self.options.refresh()
        obs_buf, act_buf, rew_buf, next_buf = [], [], [], []
        terminated = truncated = False
        next_obs, info = self.obs, {}
        for _ in range(cfg.t_max):
            action = self.sample(self.obs, self.rng)
            env_action = action if self.discrete else np.clip(action, -1.0, 1.0)
            next_obs, reward, terminated, truncated, info = self.env.step(env_action)
            reward = float(reward)
            obs_buf.append(self.obs)
            act_buf.append(action)
            rew_buf.append(reward)
            next_buf.append(next_obs)
            self.episode.step(reward)
            if terminated or truncated:
                break
            self.obs = next_obs

        steps = len(rew_buf)
        finished = terminated or truncated
        obs_np = np.asarray(obs_buf, dtype=np.float32)
        if self.ptf:  # the options of the rollout, played after it (they never steer π)
            opt_np, beta_np = self.options.play_rollout(
                np.concatenate([obs_np[:1], np.asarray(next_buf, dtype=np.float32)]), finished)
        if finished:
            self._finish_episode(info.get("is_success"))
        obs_t = torch.as_tensor(obs_np)
        act_t = torch.as_tensor(np.asarray(act_buf))
        if terminated:
            bootstrap = 0.0
        else:  # t_max reached or truncated: bootstrap from V(s_T) (truncation is not an end)
            with torch.no_grad():
                bootstrap = float(self.critic(torch.as_tensor(
                    np.asarray(next_obs, dtype=np.float32)).unsqueeze(0))[0])
        returns = n_step_returns(torch.tensor(rew_buf, dtype=torch.float32), bootstrap, cfg.gamma)

        dist = self.actor(obs_t)
        values = self.critic(obs_t)
        log_probs = self.actor.log_prob(dist, self.scored_actions(act_t))
        entropies = self.actor.entropy(dist)
        policy_loss, value_loss, entropy = a3c_loss(log_probs, entropies, values, returns,
                                                    cfg.entropy_coef)
        loss = policy_loss + value_loss
        report = {"policy_loss": float(policy_loss.detach()), "value_loss": float(value_loss.detach()),
                  "entropy": float(entropy)}
        transfer_grads = None
        if self.ptf:
            opt_t = torch.as_tensor(opt_np)
            stacked = self.evaluate_sources(obs_t)
            t_clock = transfer_time(cfg.transfer_clock, seams.counter, cfg.total_steps)
            beta = torch.as_tensor(beta_np)
            weights = transfer_weight(beta, t_clock, cfg.transfer_weight, cfg.f_decay)
            l_transfer = transfer_loss(dist, active_source_params(stacked, opt_t), weights,
                                       cfg.source_std_floor, cfg.imitate_std)
            transfer_grads = transfer_gradients(self.actor_params, l_transfer, cfg.transfer_scale)
            if transfer_grads is None:
                loss = loss + cfg.imitation_coef * l_transfer
            report.update(transfer_loss=float(l_transfer.detach()), f=float(f_time(t_clock, cfg.f_decay)),
                          beta=float(beta.mean()), transfer_weight=float(weights.mean()),
                          epsilon=self.options.epsilon)

        if self.stop_if_not_finite(loss, report):
            return
        for p in self.params:
            p.grad = None
        loss.backward()
        if transfer_grads is not None:
            report["pg_grad_norm"] = apply_transfer_gradient(
                self.actor_params, transfer_grads, cfg.imitation_coef, report["transfer_weight"])
        report["grad_norm"] = self.clip_gradients()
        seams.push_gradients(self.actor, self.critic)

        seams.add_counters(env_steps=steps, episodes=int(finished), updates=1)
        if self.ptf:
            self._push_transitions(obs_t, act_t, rew_buf, next_buf, terminated, opt_t, stacked)
        self.losses.add(report)
        self.losses.send_due(seams, self.rank)
        if finished:
            self.obs, _ = self.env.reset()
            self.episode.reset()
            if self.ptf:
                self.options.begin_episode(self.obs)

    def scored_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """The actions log π is taken of: as sampled, or (``--log-prob-of clipped``, continuous)
        as clipped into [-1, 1] for the env."""
        if self.discrete or self.cfg.log_prob_of == "sampled":
            return actions
        return actions.clamp(-1.0, 1.0)

    def stop_if_not_finite(self, loss: torch.Tensor, report: dict) -> bool:
        """A NaN / inf loss stops the run, naming the loss and the step (the update is skipped)."""
        if torch.isfinite(loss):
            return False
        bad = [k for k, v in report.items() if not np.isfinite(v)] or ["loss"]
        self.seams.send({"kind": "fatal", "who": f"worker {self.rank}",
                         "error": f"non-finite {', '.join(bad)} at env step "
                                  f"{self.seams.counter('env_steps')}"})
        self.seams.request_stop()
        return True

    def clip_gradients(self) -> float:
        """Clip the actor's and the critic's gradients each to norm ``max_grad_norm``.

        Separately: the critic's gradient scales with the returns (CartPole's reach 100) and
        would otherwise shrink the actor's step whenever the value error is large.
        Returns the actor's pre-clip norm.
        """
        norm = clip_grad_norm(self.actor_params, self.cfg.max_grad_norm)
        clip_grad_norm(self.critic_params, self.cfg.max_grad_norm)
        return norm

    def _finish_episode(self, success: bool | None) -> None:
        self.seams.send(episode_message(self.rank, self.episode, success,
                                        self.options if self.ptf else None))

    def _push_transitions(self, obs_t, act_t, rewards, next_obs, terminated, opt_t, stacked):
        """One rollout's ``(s, a, r, s′, terminated, o, m)`` as one queue message; never blocks."""
        executed = act_t if self.discrete else act_t.clamp(-1.0, 1.0)
        mask = applicability_mask(stacked, executed, opt_t, self.cfg.mask_k)
        term = np.zeros(len(rewards), np.float32)
        term[-1] = float(terminated)  # an A3C rollout ends at the latest with its episode
        self.seams.push_transitions(transition_batch(obs_t, executed, rewards, next_obs, term,
                                                     opt_t, mask))
