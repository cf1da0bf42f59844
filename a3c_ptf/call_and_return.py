"""The worker's side of the option module: which source is active, and when it terminates.

Alg. 1 l. 6 and 12: an option is chosen ε-greedily on ``Q_o(s, ·)`` at episode start; after
every step the active option terminates with probability ``β(s′, o)`` and a new one is chosen at
``s′`` (it may be the same). The agent always acts with its own policy π (PTF); Deep-CAPS instead executes the
option. The option network here is the worker's read-only copy of the central learner's, pulled
when the learner's published version moves.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from a3c_ptf.contract import TRANSITION_FIELDS, Counter, Seams
from a3c_ptf.networks import MIN_STD, OptionNetwork, build_option_network, linears
from a3c_ptf.options import EpsilonSchedule, as_numpy
from a3c_ptf.transfer import BUDGET_CLOCK


class PlayedRollout(NamedTuple):
    """What :meth:`CallAndReturn.play_with_sources` gives a PTF-A3C rollout."""

    options: np.ndarray  #: o_0 … o_{T−1}
    beta: np.ndarray  #: β(s_t, o_t), Eq. (7)'s weight
    stacked: tuple  #: every source's ``(probs,)`` or ``(μ, σ)``, numpy [T, n, ·]
    mask: np.ndarray  #: the applicability mask m [T, K] (Alg. 2 l. 3)
    source: tuple  #: the active option's source at each step, numpy [T, ·]
    stats: dict  #: the means of Q(s_t, ·), of its spread and of β(s_t, o_t), and the ε used
    #: Eq. (7)'s term where it was asked for (:class:`TransferInputs`), else None: (w_t, L_H's
    #: gradient at π's outputs (two arrays, the second empty for discrete π), L_H, the means
    #: of w_t, of the gate and of V(s_t))
    transfer: tuple | None = None


class TransferInputs(NamedTuple):
    """What :meth:`CallAndReturn.play_with_sources` needs to compute Eq. (7)'s term in the same
    call (a3c_ptf/rollout_kernel.py ``played_transfer``)."""

    pi: tuple  #: π's outputs on s_0 … s_{T−1}: (log π, empty) or (μ, σ), float32 [T, ·]
    values: np.ndarray  #: V(s_t) [T] float32 (``value_gate``, and the mean reported)
    f: float  #: f(t) of Eq. (7) on the run's clock
    mode: int  #: f(β_o, t) as a3c_ptf/transfer.py ``TRANSFER_WEIGHTS`` indexes it
    coef: float  #: what L_H's gradient is scaled by (λ, or 1 where λ is applied later)
    value_gate: bool  #: w_t = 0 where Q(s_t, o_t) ≤ V(s_t) (``--transfer-gate value``)
    std_floor: float  #: a Gaussian source's σ taken as at least this (0: as it is)
    imitate_std: bool  #: False: a Gaussian source's σ taken as at least π's
    mean_limit: float  #: a Gaussian source's μ clamped into ± this where < 1


_EMPTY_ROWS = np.zeros((0, 0), np.float32)
#: No transfer term: the kernel then computes only the weights (of f = 0).
_NO_TRANSFER = TransferInputs((_EMPTY_ROWS, _EMPTY_ROWS), np.zeros(0, np.float32), 0.0, 3, 0.0,
                              False, 0.0, True, 1.0)


class CallAndReturn:
    """Call-and-return execution of the ε-greedy policy over options (Alg. 1 l. 6, 12).

    Compiled (a3c_ptf/rollout_kernel.py, which says how the draws are made): the option
    network's forward, the termination draws and the ε-greedy choices.
    """

    def __init__(self, option_net: OptionNetwork, seams: Seams, epsilon: EpsilonSchedule,
                 rng: np.random.Generator, budget: tuple[int, int] | None = None):
        from a3c_ptf import rollout_kernel  # numba: only the PTF processes import it

        self.net = option_net
        self.seams = seams  # option network versions and the global counters
        self.schedule = epsilon
        # (total_steps, learning_starts) with the budget clock: ε then counts the clock's t
        # since learning started, not finished episodes (whose length differs per domain).
        self.budget = budget
        self.rng = rng
        self.n = option_net.n_options
        self.version = -1
        self._option = 0  # -1: the episode's first choice is still to be made (begin_episode)
        self._first_obs = None
        self.episode_switches = 0
        self.episode_option_steps = np.zeros(self.n, np.int64)
        #: Q(s_t, ·) of the last rollout played, [T, n] (its diagnostics and the value gate reuse it)
        self.rollout_q: np.ndarray | None = None
        for p in self.net.parameters():
            p.requires_grad_(False)
        self._kernel = rollout_kernel
        # numpy views of the parameters (torch's [out, in] layout): pulls show through them
        trunk = linears(option_net.trunk)
        self._obs_dim = trunk[0].in_features
        view = lambda t: t.detach().numpy()  # noqa: E731
        self._arrays = (tuple(view(l.weight) for l in trunk), tuple(view(l.bias) for l in trunk),
                        rollout_kernel.ACTIVATION_CODES[option_net.activation],
                        view(option_net.q_head.weight), view(option_net.q_head.bias),
                        view(option_net.beta_head.weight), view(option_net.beta_head.bias),
                        option_net.q_tanh)

    def refresh(self) -> None:
        """Pull the learner's option network if it published a new version."""
        if self.seams.option_version() != self.version:
            self.version = self.seams.pull_option_network(self.net)

    @property
    def epsilon(self) -> float:
        """ε (Table 4): 1 until option learning starts, then falls per finished episode."""
        start = self.seams.counter(Counter.LEARNING_START_EPISODE)
        if start < 0:
            return self.schedule.start
        if self.budget is not None:
            total, learning_starts = self.budget
            since = self.seams.counter(Counter.ENV_STEPS) - learning_starts
            return self.schedule.value(max(0.0, BUDGET_CLOCK * since / max(total, 1)))
        return self.schedule.value(max(0, self.seams.counter(Counter.EPISODES) - start))

    def q_beta(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Q [B, n], β [B, n]) of the worker's option network on rows of states, in numpy."""
        rows = np.ascontiguousarray(states, dtype=np.float32).reshape(-1, self._obs_dim)
        return self._kernel.option_forward(rows, *self._arrays)

    def _draws(self, points: int) -> np.ndarray:
        """A row of uniforms ``(u_β, u_ε, u_o)`` per choice point (a3c_ptf/rollout_kernel.py)."""
        return self.rng.random((points, 3))

    def _choose(self, q: np.ndarray, draw: np.ndarray) -> int:
        return int(self._kernel.epsilon_greedy(q, self.epsilon, draw[1], draw[2]))

    def _choice_points(self, steps: int, episode_ended: bool) -> int:
        """A rollout's draws: one per step after which the option may end (none after the
        episode's last), and one first for the episode's first choice if it is still due."""
        return (steps - 1 if episode_ended else steps) + (self._option < 0)

    @property
    def option(self) -> int:
        """The active option o (the episode's first one is chosen here if it is still due)."""
        if self._option < 0:
            q, _ = self.q_beta(self._first_obs)
            self._option = self._choose(q[0], self._draws(1)[0])
        return self._option

    @option.setter
    def option(self, value: int) -> None:
        self._option = int(value)

    def begin_episode(self, obs: np.ndarray) -> None:
        """A new episode at ``obs``: its first option is chosen ε-greedily on Q(obs, ·) where it
        is first needed, by :attr:`option` or, for PTF-A3C, inside the compiled call of the
        rollout's :meth:`play_rollout` (Q(s_0, ·) is computed there anyway; one compiled call an
        episode fewer). Either way its uniforms are drawn before the rollout's termination
        draws."""
        self._option, self._first_obs = -1, obs
        self.episode_switches = 0
        self.episode_option_steps[:] = 0

    def count_step(self) -> None:
        self.episode_option_steps[self.option] += 1

    def after_step(self, next_obs: np.ndarray) -> int:
        """Sample termination from β(s′, o); choose again at s′ if it terminated."""
        option = self.option  # the episode's first choice, if still due, draws first
        q, beta = self.q_beta(next_obs)
        draw = self._draws(1)[0]
        if draw[0] < beta[0, option]:
            new = self._choose(q[0], draw)
            self.episode_switches += new != option
            self._option = new
        return self._option

    def play_rollout(self, states: np.ndarray, episode_ended: bool) -> tuple[np.ndarray, np.ndarray]:
        """Call-and-return over a finished rollout ``states = s_0 … s_T`` of one episode.

        PTF acts with π, never with the option, so the options of a rollout do not steer it and
        can be played after it, in one compiled call, with the draws :meth:`after_step` would
        make step by step. Returns the option active at each step ``o_0 … o_{T−1}`` and
        ``β(s_t, o_t)`` (Eq. (7)'s weight). After the last step the option may terminate at
        ``s_T`` as usual, unless the episode ended there.
        """
        q, beta = self.q_beta(states)
        steps = len(states) - 1
        draws = self._draws(self._choice_points(steps, episode_ended))
        options, active_beta, self._option, switches = self._kernel.play_options(
            q, beta, draws, self._option, self.epsilon, steps, self.episode_option_steps)
        self.episode_switches += switches
        self.rollout_q = q[:steps]
        return options, active_beta

    def play_with_sources(self, stack: SourceStack, states: np.ndarray, actions,
                          episode_ended: bool, k: float, active: bool = True,
                          self_option: bool = False,
                          transfer: TransferInputs | None = None) -> PlayedRollout:
        """:meth:`play_rollout`, and the sources on ``s_0 … s_{T−1}`` with the mask and the
        active sources (:meth:`SourceStack.targets`, ``actions`` the executed ones), in one
        compiled call where the sources are stacked; with ``transfer``, Eq. (7)'s term on the
        rollout in that call too (``PlayedRollout.transfer``; None where the sources are not
        stacked)."""
        steps = len(states) - 1
        if not stack.stacked:
            epsilon = self.epsilon  # as play_rollout reads it
            options, beta = self.play_rollout(states, episode_ended)
            q = self.rollout_q
            stacked, mask, source = stack.targets(states[:steps], actions, options, k, active,
                                                  self_option)
            return PlayedRollout(options, beta, tuple(as_numpy(p) for p in stacked), mask, source,
                                 {"option_value": float(q.mean()),
                                  "option_value_spread": float((q.max(1) - q.min(1)).mean()),
                                  "beta": float(beta.mean()), "epsilon": epsilon})
        rows = np.ascontiguousarray(states, dtype=np.float32).reshape(-1, self._obs_dim)
        draws = self._draws(self._choice_points(steps, episode_ended))
        epsilon = self.epsilon
        given = transfer is not None
        if not given:
            transfer = _NO_TRANSFER
        options, beta, self._option, switches, q, outs, mask, chosen, term, stats = \
            self._kernel.play_with_sources(
                rows, draws, self._option, epsilon, steps, self.episode_option_steps,
                *self._arrays, *stack._args, _kernel_actions(actions), float(k), active,
                int(self_option), stack.memo, stack.memo_on, *transfer.pi, transfer.values,
                *transfer[2:])
        stack.check_memo()
        self.episode_switches += switches
        self.rollout_q = q[:steps]
        width = 1 if stack.discrete else 2  # (probs,) or (μ, σ): the kernel's second is empty
        mean_q, spread, mean_beta, mean_weight, mean_gate, mean_value = stats.tolist()
        if given:
            weights, grad_first, grad_second, l_transfer = term
            term = (weights, (grad_first, grad_second), l_transfer, mean_weight, mean_gate,
                    mean_value)
        return PlayedRollout(options, beta, outs[:width], mask, chosen[:width],
                             {"option_value": mean_q, "option_value_spread": spread,
                              "beta": mean_beta, "epsilon": epsilon}, term if given else None)

    @torch.no_grad()
    def active_beta(self, obs: torch.Tensor, options: torch.Tensor) -> torch.Tensor:
        """β(s_t, o_t) on a rollout batch, for the weight f(β_o, t) of Eq. (7)."""
        _, beta = self.net(obs)
        return beta.gather(1, options.unsqueeze(1)).squeeze(1)

    @torch.no_grad()
    def option_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s_t, ·) on a rollout batch, [T, n]: ``--transfer-gate value`` and the diagnostics."""
        q, _ = self.net(obs)
        return q


@torch.no_grad()
def evaluate_sources(sources, obs: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """Every source on the whole rollout batch at once: ``(probs[T,n,A],)`` or ``(μ, σ)[T,n,D]``."""
    per_source = [s.dist_params(obs) for s in sources]
    return tuple(torch.stack([p[i] for p in per_source], dim=1)
                 for i in range(len(per_source[0])))


#: The most states a :class:`SourceStack`'s memo keeps (a grid has a few hundred).
MEMO_ENTRIES = 4096


def new_memo(entries: int, obs_dim: int, n: int, first_width: int, second_width: int) -> tuple:
    """An empty memo of the sources' outputs for ``entries`` states, as
    a3c_ptf/rollout_kernel.py ``memo_sources_forward`` takes it."""
    slots = 1 << (2 * entries - 1).bit_length()  # a power of 2, at least twice the entries
    return (np.full(slots, -1, np.int64), np.zeros(slots, np.int64),
            np.zeros((entries, obs_dim), np.float32),
            np.zeros((entries, n, first_width), np.float32),
            np.zeros((entries, n, second_width), np.float32), np.zeros(3, np.int64))


class SourceStack:
    """All sources as one batched MLP: ``evaluate_sources`` in one compiled call.

    The sources are fixed, so their weights are stacked once, ``[n, out, in]`` per layer
    (a3c_ptf/rollout_kernel.py ``sources_forward``); a rollout batch then costs one call for all
    sources instead of a few torch calls per source (with the options' work too:
    :meth:`CallAndReturn.play_with_sources`). Sources of different shapes (user-supplied files)
    fall back to :func:`evaluate_sources`.

    Being fixed, the sources also give a state what they gave it before: the PTF-A3C rollout
    looks each state up in a memo first (``memo_sources_forward``). Where states do not
    repeat (continuous observations), the memo fills with states never seen again; once it is
    full and fewer than half the lookups were found, it is dropped.
    """

    def __init__(self, sources, std_ceiling: float = 0.0):
        from a3c_ptf import rollout_kernel  # numba: only the PTF processes import it

        self._kernel = rollout_kernel
        self.sources = list(sources)
        self.std_ceiling = std_ceiling  # continuous: σ taken as at most this (0: as it is)
        actors = [s.actor for s in self.sources]
        # An actor with other heads (a Stable-Baselines3 Gaussian) says so with stackable=False.
        self.stacked = (bool(actors) and all(getattr(a, "stackable", True) for a in actors)
                        and all(_same_shape(actors[0], a) for a in actors[1:]))
        if not self.stacked:
            return
        first = actors[0]
        self.discrete = first.discrete
        heads = ("logits_head",) if first.discrete else ("mean_head", "std_head")

        def stack(layers):
            return (tuple(np.stack([l.weight.detach().numpy() for l in per]) for per in layers),
                    tuple(np.stack([l.bias.detach().numpy() for l in per]) for per in layers))

        layers = stack([[a._linears[i] for a in actors] for i in range(len(first._linears))])
        heads = stack([[getattr(a, h) for a in actors] for h in heads])
        constant = np.array([not any(w[i].any() for w in heads[0]) for i in range(len(actors))])
        # sources_forward's arguments after the rows: the first layer side by side and
        # transposed, the layers, the heads, σ's floor and bounds
        first_t = np.ascontiguousarray(layers[0][0].reshape(-1, layers[0][0].shape[2]).T)
        self._args = (first_t, *layers, rollout_kernel.ACTIVATION_CODES[first.activation], *heads,
                      constant, first.discrete, float(getattr(first, "std_min", 0.0) or MIN_STD),
                      float(getattr(first, "std_max", 0.0)), float(std_ceiling))
        self._memo_shape = (first_t.shape[0], len(actors), heads[0][0].shape[1],
                            0 if first.discrete else heads[0][-1].shape[1])
        self.memo = new_memo(MEMO_ENTRIES, *self._memo_shape)
        self.memo_on = True

    def check_memo(self) -> None:
        """Drop the memo if it is full and fewer than half the lookups found their state."""
        counts = self.memo[-1]
        if not self.memo_on or counts[0] < len(self.memo[2]):  # not full: one read a rollout
            return
        _, lookups, hits = counts
        if 2 * hits < lookups:
            self.memo_on = False
            self.memo = new_memo(1, *self._memo_shape)  # the kernel's types, no memory

    @property
    def memo_counts(self) -> dict:
        """The memo's entries, lookups and hits so far."""
        return dict(zip(("entries", "lookups", "hits"), self.memo[-1].tolist()))

    def __call__(self, obs) -> tuple[torch.Tensor, ...]:
        """``(probs[T,n,A],)`` or ``(μ, σ)[T,n,D]``, as :func:`evaluate_sources` (σ at most
        ``std_ceiling``)."""
        if not self.stacked:
            out = evaluate_sources(self.sources, torch.as_tensor(obs))
            if self.std_ceiling and len(out) == 2:
                return out[0], out[1].clamp_max(self.std_ceiling)
            return out
        x = np.ascontiguousarray(as_numpy(obs), dtype=np.float32)
        return self._outputs(self._kernel.sources_forward(x, *self._args))

    def _outputs(self, pair, wrap=torch.from_numpy) -> tuple:
        """The kernel's two arrays as ``(probs,)`` (discrete: the second is empty) or ``(μ, σ)``."""
        return (wrap(pair[0]),) if self.discrete else (wrap(pair[0]), wrap(pair[1]))

    def targets(self, obs, actions, options, k: float, active: bool = True,
                self_option: bool = False) -> tuple[tuple, np.ndarray, tuple]:
        """A rollout's sources, applicability mask and active sources (as :meth:`__call__`,
        :func:`applicability_mask`'s m in numpy, and :func:`active_source_params` of the
        options, ``--self-option``'s π as source n − 1)."""
        actions = _kernel_actions(actions)
        options = np.ascontiguousarray(as_numpy(options), dtype=np.int64)
        stacked = self(obs)
        mask, *chosen = _targets(self._kernel, stacked, actions, options, k, active, self_option)
        return stacked, mask, tuple(chosen[:len(stacked)])


def _kernel_actions(actions) -> np.ndarray:
    """The executed actions as source_targets takes them: [T, 1] (discrete) or [T, D]."""
    actions = as_numpy(actions)
    return np.ascontiguousarray(actions.reshape(len(actions), -1))


def _targets(kernel, stacked, actions, options, k, active, self_option):
    params = [np.ascontiguousarray(as_numpy(p), dtype=np.float32) for p in stacked]
    return kernel.source_targets(params[0], params[-1], len(params) == 1, actions, options,
                                 float(k), active, int(self_option))


def _same_shape(a, b) -> bool:
    pa, pb = [p.shape for p in a.parameters()], [p.shape for p in b.parameters()]
    return (a.discrete == b.discrete and a.activation == b.activation and pa == pb
            and all(getattr(a, k, 0.0) == getattr(b, k, 0.0) for k in ("std_max", "std_min")))


def active_source_params(stacked: tuple[torch.Tensor, ...], options: np.ndarray) -> tuple:
    """The active option's source parameters at each step, in numpy: ``(probs[T,A],)`` or
    ``(μ, σ)[T,D]``."""
    idx = np.arange(len(options))
    return tuple(p.numpy()[idx, options] for p in stacked)


def applicability_mask(stacked, actions, options, k: float, active: bool = True,
                       self_option: bool = False) -> np.ndarray:
    """The applicability mask m (Alg. 2 l. 3), [T, n] float32 in numpy, for discrete or
    continuous sources (a3c_ptf/rollout_kernel.py ``source_targets`` says when a source
    selects a); ``active`` False leaves the active option out unless its source selects a
    (``--mask-active selected``); ``self_option`` adds a last column of ones: π selects its own
    actions."""
    from a3c_ptf import rollout_kernel

    options = np.ascontiguousarray(as_numpy(options), dtype=np.int64)
    return _targets(rollout_kernel, stacked, _kernel_actions(actions), options, k, active,
                    self_option)[0]


def build_call_and_return(cfg, obs_dim: int, n_options: int, seams: Seams,
                          rng: np.random.Generator) -> CallAndReturn:
    """A worker's CallAndReturn over a fresh local option network, synced with the learner's."""
    net = build_option_network(cfg, obs_dim, n_options)
    schedule = EpsilonSchedule(cfg.epsilon_start, cfg.epsilon_end, cfg.epsilon_decay)
    budget = (cfg.total_steps, cfg.learning_starts) if cfg.epsilon_clock == "budget" else None
    options = CallAndReturn(net, seams, schedule, rng, budget)
    options.refresh()
    return options


def transition_batch(obs, executed, rewards, next_obs, terminated, options, mask) -> tuple:
    """One queue message ``(s, a, r, s′, terminated, o, m)`` of per-step numpy arrays (Alg. 1 l. 11),
    laid out as ``a3c_ptf.contract.TRANSITION_FIELDS`` says.

    ``terminated`` is per step, so one batch may span several episodes (PPO rollouts, Deep-CAPS).
    """
    batch = []
    for x, dtype in zip((obs, executed, rewards, next_obs, terminated, options, mask),
                        _FIELD_DTYPES):
        x = x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x, dtype)
        batch.append(x if dtype is None else x.astype(dtype, copy=False))
    return tuple(batch)


_FIELD_DTYPES = tuple(dtype for _, dtype, _ in TRANSITION_FIELDS)
