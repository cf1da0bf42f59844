"""What the A3C and PPO workers share: the local actor and critic, the sources and the options'
call-and-return (PTF), a step with π, the transfer term of Eq. (7), and an update's way from its
loss to the shared parameters (Alg. 1 l. 18–22)."""
from __future__ import annotations

import math

import numpy as np
import torch
from torch.distributions import Normal

from a3c_ptf.a3c import clip_grad_norm
from a3c_ptf.call_and_return import (PlayedRollout, SourceStack, TransferInputs,
                                     active_source_params, applicability_mask,
                                     build_call_and_return, transition_batch)
from a3c_ptf.contract import Counter, Kind
from a3c_ptf.options import as_numpy
from a3c_ptf.shared import KeptGradients, flatten_parameters_
from a3c_ptf.sources import load_source
from a3c_ptf.transfer import (TRANSFER_WEIGHTS, apply_capped_transfer_gradient,
                              apply_transfer_gradient, backward_with_roots, f_time,
                              output_arrays, output_roots, transfer_gradients,
                              transfer_output_gradients, transfer_time, transfer_weight)
from workers.common import build_models
from workers.driver import n_options
from workers.worker_kit import Worker, episode_message

#: |μ| beyond which the tanh mean head counts as saturated (pre-activation past 2.5).
SATURATED_MEAN = math.tanh(2.5)


#: Up to this many values, a mean is summed in Python: numpy's reduction costs ~3× as much there.
_SMALL = 64


def transfer_coef(cfg) -> float:
    """What L_H's gradient is scaled by when it is computed: λ, or 1 under the ``relative``
    scale, where λ is a share of the policy gradient applied afterwards."""
    return 1.0 if cfg.transfer_scale == "relative" else cfg.imitation_coef


def _mean(x: np.ndarray) -> float:
    """A rollout statistic's mean, as a float (summed in float64)."""
    n = x.size
    if not n:
        return float("nan")
    if n <= _SMALL:
        return sum(x.ravel().tolist()) / n
    return float(x.sum(dtype=np.float64)) / n


class TransferTerm:
    """λ·f(β_o, t)·L_H, L_H = H(π_o‖π) (Alg. 1 l. 18, Eq. (7)) over one rollout: the active
    option's source and its weight at each step, computed once, then attached to each update.

    A rollout's few numbers live in numpy (torch's per-call cost is ~10× numpy's at this size);
    L_H's gradient enters the loss's backward at π's outputs (:meth:`backward`), in closed form
    (:func:`transfer_output_gradients`), so L_H has no graph of its own.
    """

    def __init__(self, cfg, counter, source: tuple, beta, epsilon: float, gate=None,
                 diagnostics: dict | None = None):
        self.cfg = cfg
        t_clock = transfer_time(cfg.transfer_clock, counter, cfg.total_steps)
        beta = as_numpy(beta)
        f = f_time(t_clock, cfg.f_decay)
        self.weights = transfer_weight(beta, t_clock, cfg.transfer_weight, cfg.f_decay)
        if gate is not None:
            gate = as_numpy(gate)
            self.weights = self.weights * gate
        #: The active option's source at each step (``(probs,)`` or ``(μ, σ)``, numpy).
        self.source = source
        #: What the rollout's reports carry besides each update's L_H (with the ε of the
        #: policy over options, read once per rollout as f and β are).
        self._weight_mean_all = _mean(self.weights)
        self.summary = {"f": f, "transfer_weight": self._weight_mean_all, "epsilon": epsilon}
        if "beta" not in (diagnostics or {}):
            self.summary["beta"] = _mean(beta)
        if gate is not None:
            self.summary["transfer_gate_open"] = _mean(gate)
        self.summary.update(diagnostics or {})
        self._grads = None
        self._roots = None
        self._weight_mean = 0.0
        self._computed = None

    @classmethod
    def played(cls, cfg, played: PlayedRollout, dist, f: float, gated: bool) -> TransferTerm:
        """The term as the rollout's compiled call computed it (``PlayedRollout.transfer``, from
        :class:`TransferInputs` of π's distribution ``dist`` and f = ``f``): :meth:`attach`
        then uses its gradient for ``dist``. ``gated``: a gate was applied (its mean is
        reported, as ``transfer_gate_open``)."""
        weights, grads, l_transfer, mean_weight, mean_gate, mean_value = played.transfer
        term = cls.__new__(cls)
        term.cfg, term.weights, term.source = cfg, weights, played.source
        term._weight_mean_all = mean_weight
        term.summary = {"f": f, "transfer_weight": mean_weight, **played.stats,
                        "value": mean_value}
        if gated:
            term.summary["transfer_gate_open"] = mean_gate
        term._grads = term._roots = None
        term._weight_mean = 0.0
        term._computed = (dist, grads, l_transfer)
        return term

    def attach(self, dist, actor_params: list, report: dict,
               idx: torch.Tensor | None = None) -> None:
        """λ·L_H on the steps ``idx`` (all: None), for π's distribution ``dist`` on them: under
        the ``absolute`` scale its gradient at π's outputs, for :meth:`backward`; under
        ``relative`` and ``capped`` its gradient on ``actor_params``, for :meth:`after_backward`
        (a3c_ptf/transfer.py). Call before :meth:`backward`."""
        cfg = self.cfg
        computed = self._computed
        if computed is not None and idx is None and dist is computed[0]:
            outputs, grads = output_roots(dist, computed[1], cfg.imitate_mean_only)
            l_transfer = computed[2]
        else:
            weights, source = self.weights, self.source
            if idx is not None:
                idx = as_numpy(idx)
                weights, source = weights[idx], tuple(p[idx] for p in source)
            outputs, grads, l_transfer = transfer_output_gradients(
                dist, source, weights, transfer_coef(cfg), cfg.source_std_floor,
                cfg.imitate_std, cfg.imitate_mean_only, cfg.source_mean_limit)
        self._grads = transfer_gradients(actor_params, outputs, cfg.transfer_scale, grads)
        self._weight_mean = self._weight_mean_all if idx is None else _mean(weights)
        report.update(transfer_loss=l_transfer, **self.summary)
        self._roots = (outputs, grads) if self._grads is None else None

    def backward(self, loss: torch.Tensor) -> None:
        """``loss``'s backward; under the ``absolute`` scale with λ·∇L_H (:meth:`attach`) entering
        at π's outputs in the same pass (Alg. 1 l. 18: the gradient of loss + λ·L_H)."""
        roots, self._roots = self._roots, None
        if roots is None:
            if loss.requires_grad:
                loss.backward()
        else:  # with the loss's, or (an imitation step: no graph) L_H's alone
            backward_with_roots(loss if loss.requires_grad else None, *roots)

    def after_backward(self, actor_params: list, report: dict) -> None:
        """``relative`` scale: the kept gradient, rescaled to a share of the policy gradient;
        ``capped``: added as it is, shrunk to at most ``transfer_cap`` × the policy gradient."""
        if self._grads is None:
            return
        if self.cfg.transfer_scale == "capped":
            report["pg_grad_norm"] = apply_capped_transfer_gradient(
                actor_params, self._grads, self.cfg.transfer_cap)
        else:
            report["pg_grad_norm"] = apply_transfer_gradient(
                actor_params, self._grads, self.cfg.imitation_coef, self._weight_mean)


class PolicyWorker(Worker):
    """The base of the A3C and PPO workers: env, models, sources, options, episode messages and
    seams; each subclass writes its own rollout and loss."""

    def __init__(self, rank: int, config, source_paths, seams, restart: int = 0):
        super().__init__(rank, config, seams, restart)
        self.actor, self.critic = build_models(self.cfg, self.env.observation_space,
                                               self.env.action_space)
        self.discrete = self.actor.discrete
        self.actor_params = list(self.actor.parameters())
        self.critic_params = list(self.critic.parameters())
        self.params = self.actor_params + self.critic_params
        # θ′, θ′_v in one flat tensor, laid out as the shared θ, θ_v are: the pull is one copy
        flatten_parameters_(self.params)
        self.sample = self.actor.numpy_sampler()  # reads the local actor's parameters live
        #: The gradients kept in one buffer (:class:`KeptGradients`), once an update has shown
        #: that every parameter gets one; None before.
        self.kept_gradients: KeptGradients | None = None
        self.ptf = self.cfg.algo in ("ptf-a3c", "ptf-ppo")
        if self.ptf:
            self.sources = [load_source(p, self.env) for p in source_paths]
            self.evaluate_sources = SourceStack(self.sources, self.cfg.source_std_ceiling)
            self.options = build_call_and_return(
                self.cfg, self.obs.shape[0],
                n_options(self.cfg, len(self.sources), self.env.action_space), seams, self.rng)
            self.options.begin_episode(self.obs)

    # ------------------------------------------------------------------------------------
    def step_with_policy(self) -> tuple:
        """One env step with a ∼ π(s) (Alg. 1 l. 8–9): the action as sampled (the env gets it
        clipped into [-1, 1]) and the env's reply, the reward as a float."""
        action = self.sample(self.obs, self.rng)
        env_action = action if self.discrete else np.clip(action, -1.0, 1.0)
        next_obs, reward, terminated, truncated, info = self.env.step(env_action)
        return action, next_obs, float(reward), terminated, truncated, info

    def active_sources(self, stacked, options) -> tuple:
        """The active option's source at each step (numpy), ``--self-option``'s π as source
        n − 1 (its steps' transfer weight is 0)."""
        return active_source_params(stacked, np.minimum(as_numpy(options), len(self.sources) - 1))

    def play_options(self, states: np.ndarray, executed, episode_ended: bool,
                     transfer: TransferInputs | None = None) -> PlayedRollout:
        """A rollout's options played after it, with its sources, mask and active sources
        (a3c_ptf/call_and_return.py ``CallAndReturn.play_with_sources``), and with
        ``transfer`` Eq. (7)'s term too where the sources are stacked."""
        cfg = self.cfg
        return self.options.play_with_sources(self.evaluate_sources, states, executed,
                                              episode_ended, cfg.mask_k,
                                              active=cfg.mask_active == "always",
                                              self_option=cfg.self_option, transfer=transfer)

    def play_with_transfer(self, states: np.ndarray, executed, episode_ended: bool, dist,
                           values: torch.Tensor, obs: torch.Tensor):
        """(:meth:`play_options`, the rollout's :class:`TransferTerm` for π's distribution
        ``dist`` on it): both from one compiled call where the sources are stacked."""
        cfg = self.cfg
        t = transfer_time(cfg.transfer_clock, self.seams.counter, cfg.total_steps)
        f = f_time(t, cfg.f_decay)
        inputs = None
        if self.evaluate_sources.stacked:
            inputs = TransferInputs(
                output_arrays(dist), values.detach().numpy().reshape(-1), f,
                TRANSFER_WEIGHTS.index(cfg.transfer_weight), transfer_coef(cfg),
                cfg.transfer_gate == "value", cfg.source_std_floor, cfg.imitate_std,
                cfg.source_mean_limit)
        played = self.play_options(states, executed, episode_ended, inputs)
        if played.transfer is None:
            return played, self.transfer_term(played.source, played.options, played.beta, obs,
                                              values, self.options.rollout_q, played.stats)
        gated = cfg.transfer_gate == "value" or cfg.self_option
        return played, TransferTerm.played(cfg, played, dist, f, gated)

    def executed_actions(self, actions):
        """The actions as the env got them (continuous: clipped into [-1, 1])."""
        return actions if self.discrete else np.clip(as_numpy(actions), -1.0, 1.0)

    def transfer_term(self, source: tuple, options, beta, obs: torch.Tensor, values: torch.Tensor,
                      q: np.ndarray | None = None, stats: dict | None = None) -> TransferTerm:
        """This rollout's Eq. (7) term, at the global clock t as it stands now: ``source`` the
        active sources (:meth:`active_sources`), ``options`` o_t and ``beta`` β(s_t, o_t) (arrays
        or tensors); ``values`` V(s_t) for ``--transfer-gate value``; ``q`` Q(s_t, ·) where the
        rollout's options were played from it (else computed here), ``stats`` its diagnostics
        where they were computed with it (``PlayedRollout.stats``)."""
        v = as_numpy(values.detach()).reshape(-1)
        if stats is None or self.cfg.transfer_gate == "value":
            q = as_numpy(self.options.option_values(obs)) if q is None else q
        # Whether the option values can tell the options apart, and their level against π's V.
        diagnostics = dict(stats) if stats is not None else {
            "option_value": _mean(q), "option_value_spread": _mean(q.max(1) - q.min(1))}
        diagnostics["value"] = _mean(v)
        gate = None
        if self.cfg.transfer_gate == "value":
            gate = (q[np.arange(len(q)), as_numpy(options).astype(np.int64)] > v).astype(np.float32)
        if self.cfg.self_option:  # π imitates nothing while the option "self" is active
            imitating = (as_numpy(options) < len(self.sources)).astype(np.float32)
            gate = imitating if gate is None else as_numpy(gate) * imitating
        epsilon = stats["epsilon"] if stats is not None else self.options.epsilon
        return TransferTerm(self.cfg, self.seams.counter, source, beta, epsilon, gate, diagnostics)

    @staticmethod
    def policy_report(dist) -> dict:
        """π's σ and the share of its mean's dimensions that tanh has saturated (|μ| > tanh 2.5,
        where tanh' < 0.03 and the policy gradient barely moves μ), for continuous actions."""
        if not isinstance(dist, Normal):
            return {}
        mean = dist.loc.detach()
        return {"action_std": float(dist.scale.detach().mean()),
                "mean_saturation": float((mean.abs() > SATURATED_MEAN).float().mean())}

    def scored_actions(self, actions: torch.Tensor) -> torch.Tensor:
        """The actions log π is taken of: as sampled, or (``--log-prob-of clipped``, continuous)
        as clipped into [-1, 1] for the env."""
        if self.discrete or self.cfg.log_prob_of == "sampled":
            return actions
        return actions.clamp(-1.0, 1.0)

    def apply_update(self, loss: torch.Tensor, report: dict,
                     transfer: TransferTerm | None = None) -> bool:
        """Alg. 1 l. 18–22: the gradients of the loss and of the transfer term (attached, or, at
        the ``relative`` and ``capped`` scales, added after), clipped, onto the shared
        parameters; False if the loss or L_H is not finite (nothing applied)."""
        if self.stop_if_not_finite(loss, report):
            return False
        kept = self.kept_gradients
        if kept is not None and loss.requires_grad:
            kept.zero_()
        else:  # before the buffer, or an imitation step (L_H alone: the critic gets none)
            for p in self.params:
                p.grad = None
        if transfer is None:
            loss.backward()
        else:
            transfer.backward(loss)
            transfer.after_backward(self.actor_params, report)
        if kept is None and all(p.grad is not None for p in self.params):
            self.kept_gradients = KeptGradients(self.params, len(self.actor_params),
                                                len(self.critic_params))
        report["grad_norm"] = self.clip_gradients()
        self.seams.push_gradients(self.actor, self.critic)
        return True

    def stop_if_not_finite(self, loss: torch.Tensor, report: dict) -> bool:
        """A NaN / inf loss or L_H stops the run, naming it and the step (the update is skipped)."""
        if torch.isfinite(loss) and math.isfinite(report.get("transfer_loss", 0.0)):
            return False
        bad = [k for k, v in report.items() if not np.isfinite(v)] or ["loss"]
        self.seams.send({"kind": Kind.FATAL, "who": f"worker {self.rank}",
                         "error": f"non-finite {', '.join(bad)} at env step "
                                  f"{self.seams.counter(Counter.ENV_STEPS)}"})
        self.seams.request_stop()
        return True

    def clip_gradients(self) -> float:
        """Clip the actor's and the critic's gradients each to norm ``max_grad_norm``.

        Separately: the critic's gradient scales with the returns (CartPole's reach 100) and
        would otherwise shrink the actor's step whenever the value error is large.
        Returns the actor's pre-clip norm.
        """
        kept = self.kept_gradients
        if kept is not None and kept.bound():  # one op a network, on the kept buffer
            norm = kept.clip_(0, self.cfg.max_grad_norm)
            kept.clip_(1, self.cfg.max_grad_norm)
            return norm
        norm = clip_grad_norm(self.actor_params, self.cfg.max_grad_norm)
        clip_grad_norm(self.critic_params, self.cfg.max_grad_norm)
        return norm

    def finish_episode(self, success: bool | None) -> None:
        """The finished episode's statistics to the supervisor."""
        self.seams.send(episode_message(self.rank, self.episode, success,
                                        self.options if self.ptf else None))

    def begin_episode(self) -> None:
        """A fresh episode: the env reset, the statistics zeroed, (PTF) an option chosen."""
        self.obs, _ = self.env.reset()
        self.episode.reset()
        if self.ptf:
            self.options.begin_episode(self.obs)

    def push_transitions(self, obs, actions, rewards, next_obs, terminated, options, stacked,
                         by_pi: bool = True, mask: np.ndarray | None = None,
                         counts: dict | None = None):
        """One rollout's ``(s, a, r, s′, terminated, o, m)`` as one queue message; never blocks
        (``terminated`` per step, Alg. 1 l. 11). ``mask``: m where :meth:`play_options` gave
        it (``actions`` are then the executed ones), else computed here from ``stacked``.
        ``by_pi`` False: the sources acted (``--execute-options``), so the option "self"
        selected only its own steps' actions. ``counts``: the rollout's counters, added with
        the push's."""
        if mask is None:
            executed = self.executed_actions(actions)
            mask = applicability_mask(stacked, executed, options, self.cfg.mask_k,
                                      active=self.cfg.mask_active == "always",
                                      self_option=self.cfg.self_option)
        else:
            executed = actions
        if self.cfg.self_option and not by_pi:
            mask[:, -1] = as_numpy(options) == len(self.sources)
        self.seams.push_transitions(transition_batch(obs, executed, rewards, next_obs, terminated,
                                                     options, mask), **(counts or {}))
