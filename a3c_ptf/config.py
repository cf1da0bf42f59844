"""The run configuration: one dataclass, the paper's defaults, one help line per field.

``launch.py`` builds its command line from these fields (``--total-steps`` for ``total_steps``),
so a new hyper-parameter is one new field here. Values the paper leaves open carry the authors'
code's or our choice; ``docs/DESIGN.md`` and ``docs/PRESETS.md`` say which is which. A run
resolves them through its preset (``a3c_ptf/presets.py``): the default preset changes PTF-A3C's
transfer per domain, ``--preset paper`` keeps these field defaults as they are.
"""
from __future__ import annotations

import math
import os
from dataclasses import MISSING, asdict, dataclass, field, fields

from a3c_ptf.contract import Counter

ALGOS = ("a3c", "ptf-a3c", "ppo", "ptf-ppo", "caps")
TRANSFER_WEIGHTS = ("ptf", "time", "constant", "none")
TRANSFER_CLOCKS = ("episodes", "updates", "budget")
TRANSFER_SCALES = ("absolute", "relative", "capped")
TRANSFER_GATES = ("none", "value")
MASK_ACTIVE = ("always", "selected")
TERMINATION_UPDATES = ("batch", "transition")
OPTION_KERNELS = ("numba", "numpy")
ACTIVATIONS = ("relu", "relu6", "tanh")
BACKENDS = ("local", "ray")
PRESETS = ("default", "paper", "authors")
LOG_PROB_OF = ("sampled", "clipped")
LR_ANNEALS = ("none", "linear")


def _f(default, help: str, group: str, **meta):
    """A dataclass field with its help line and CLI group (``choices=...``, ``nargs=...`` pass on)."""
    kw = {"default_factory": default} if callable(default) else {"default": default}
    return field(**kw, metadata={"help": help, "group": group, **meta})


@dataclass
class Config:
    """Everything a run needs; saved in every checkpoint and shown in TensorBoard as a table."""

    # --- the run ---------------------------------------------------------------------------
    algo: str = _f("ptf-a3c", "algorithm", "run", choices=ALGOS)
    preset: str = _f("default", "a set of defaults that explicit flags override: default (the "
                     "paper's, and for ptf-a3c the best measured per domain: the self option "
                     "on grid, the relative scale with the primitive options on pinball (also "
                     "ptf-ppo's), the authors' on reacher), paper (the paper's text, "
                     "literally), authors (the authors' published configuration per domain); "
                     "docs/PRESETS.md", "run", choices=PRESETS)
    env: str | None = _f(None, "grid | pinball | reacher, or any Gymnasium id with Box/Discrete "
                         "spaces (e.g. CartPole-v1); default: the task's domain, else pinball",
                         "run")
    task: str | None = _f(None, "a named task (envs/tasks.py); default: the domain's authors' target "
                          "(grid-gprime, pinball-gprime, reacher-T)", "run")
    goal: str | None = _f(None, "override the task's goal, e.g. 7,3 or 0.5,0.5", "run")
    env_kwargs: str | None = _f(None, "keyword arguments of the env as a JSON object, e.g. "
                                "'{\"g\": 5.0}' (with --task: on top of the task's own)", "run")
    workers: int = _f(lambda: os.cpu_count() or 1, "actor worker processes (default: CPU cores)",
                      "run")
    max_procs_per_core: float = _f(8.0, "refuse a run that needs more processes (workers + the "
                                   "option learner) than this many per CPU core, before any "
                                   "starts; 0: no limit", "run")
    total_steps: int = _f(2_000_000, "stop after this many env steps, all workers together", "run")
    total_episodes: int = _f(0, "also stop after this many finished episodes, all workers "
                             "together (0: no episode budget)", "run")
    reward: str | None = _f(None, "named tasks: the reward (pinball: paper, or sparse = +10 at "
                            "the goal and 0 per step; reacher: paper or dense_steps); default: "
                            "the paper's", "run")
    seed: int = _f(1, "seed of every RNG (worker k uses seed + 1000 k)", "run")
    logdir: str = _f("runs", "parent folder of the run folders", "run")
    run_name: str | None = _f(None, "run folder name; default {task}__{algo}__{seed}__{time}",
                              "run")
    checkpoint_every: float = _f(60.0, "seconds between checkpoints (a final one is always "
                                 "written)", "run")
    log_every: float = _f(2.0, "seconds between TensorBoard points and progress lines", "run")
    log_every_steps: int = _f(0, "log a progress row and the TensorBoard points every N env "
                              "steps, all workers together, instead of every --log-every "
                              "seconds (0: by wall time); curves then have the same resolution "
                              "whatever the run's speed", "run")
    policy_snapshot_every: int = _f(0, "also save the policy as a source file every N env "
                                    "steps (0: only with each checkpoint)", "run")
    sources: list[str] | None = _f(None, "source-policy files for ptf-*/caps; default: the "
                                   "shipped sources of the task's domain (ptf-a3c and ptf-ppo on "
                                   "pinball: and the primitive policies, by --preset default)",
                                   "run", nargs="+")
    backend: str = _f("local", "local (shared memory on this machine) or ray (a Ray cluster)",
                      "run", choices=BACKENDS)
    ray_address: str | None = _f(None, "with --backend ray: 'auto', HOST:PORT, or none for a "
                                 "local Ray instance", "run")
    serial: bool = _f(False, "debugging: one process runs the worker's rollouts, the option "
                      "learner's updates and the logging in turn, the same for a seed, and "
                      "breakpoint() works; only with --backend local and --workers 1 (its "
                      "default then); rows every --log-every-steps (default: total steps / 100)",
                      "run")

    # --- A3C (paper Alg. 1; Table 2 "A3C Hyperparameters") --------------------------------
    gamma: float = _f(0.99, "discount factor", "a3c")
    lr: float = _f(3e-4, "Adam learning rate of the actor and critic (ptf-a3c on pinball: 2e-3, "
                   "by --preset default)", "a3c")
    lr_anneal: str = _f("none", "linear: the learning rate falls in a straight line to 0 at "
                        "the budget's end, lr·(1 − share spent), as Mnih et al. (2016) annealed "
                        "A3C's; none: constant (the paper's). A3C, PPO and their PTF variants "
                        "(ptf-a3c on pinball: linear, by --preset default)",
                        "a3c", choices=LR_ANNEALS)
    entropy_coef: float = _f(1e-4, "entropy bonus ρ", "a3c")
    t_max: int = _f(32, "steps per rollout before an update (authors' code)", "a3c")
    max_grad_norm: float = _f(10.0, "gradient-norm clip, of the actor and of the critic each",
                              "a3c")
    hidden: int = _f(64, "units in each hidden layer of the actor and of the critic", "a3c")
    hidden_layers: int = _f(2, "hidden layers of the actor and of the critic", "a3c")
    log_prob_of: str = _f("sampled", "continuous actions: log π of the sampled action, or of "
                          "the clipped one the env receives (the authors' pinball and reacher "
                          "code)", "a3c", choices=LOG_PROB_OF)
    activation: str = _f("relu", "hidden activation (the authors used relu6)", "a3c",
                         choices=ACTIVATIONS)
    std_max: float = _f(0.0, "continuous actions: a smooth bound on π's σ, σ·M/(σ + M) "
                        "(0: none, the paper's softplus + 1e-5); actions are clipped into "
                        "[-1, 1], so a σ far above 1 only samples ±1", "a3c")
    std_min: float = _f(0.0, "continuous actions: a floor on π's σ, softplus + this (0: the "
                        "paper's 1e-5); the log-likelihood's gradient grows as 1/σ²", "a3c")

    # --- PTF (paper Sec. 4; Table 4 "PTF Hyperparameters") --------------------------------
    transfer_weight: str = _f("ptf", "ablation of Eq. (7): ptf = f(t)(1-β), time = f(t), "
                              "constant = 1, none = no transfer", "ptf", choices=TRANSFER_WEIGHTS)
    imitation_coef: float = _f(1.0, "λ on the transfer loss (paper 1; the authors' PTF-A3C 0.001, "
                                    "pinball 0.0005: docs/PRESETS.md; ptf-a3c on pinball: 0.3, "
                                    "by --preset default)", "ptf")
    f_decay: float = _f(0.001, "c in f(t) = (1 + tanh(3 - c t)) / 2", "ptf")
    transfer_clock: str = _f("episodes", "what t in f(t) counts: finished episodes (authors), "
                             "updates, or budget (env steps scaled to 0…6000 over --total-steps: with "
                             "c = 0.001 f halves at half the budget; ptf-a3c on pinball: budget, "
                             "by --preset default)", "ptf", choices=TRANSFER_CLOCKS)
    transfer_scale: str = _f("absolute", "absolute: λ·f·∇L_H as Alg. 1 l. 18 writes it; "
                             "relative: the transfer gradient is λ·mean f(β,t) × the policy "
                             "gradient's norm (a share independent of the reward scale); "
                             "capped: absolute, its norm at most --transfer-cap × the policy "
                             "gradient's (ptf-a3c and ptf-ppo on pinball: relative, by --preset "
                             "default)", "ptf",
                             choices=TRANSFER_SCALES)
    transfer_cap: float = _f(4.0, "capped scale: the most the transfer gradient's norm may be, "
                             "as a multiple of the policy gradient's", "ptf")
    source_std_floor: float = _f(0.0, "continuous sources: σ of the source taken as at least "
                                 "this in the cross-entropy (actions lie in [-1, 1])", "ptf")
    source_std_ceiling: float = _f(0.0, "continuous sources: σ of the source taken as at most "
                                   "this (0: no ceiling) in the cross-entropy and in the "
                                   "applicability mask; a source whose mean saturated can grow "
                                   "σ without bound (its actions are clipped into [-1, 1]), and "
                                   "would then widen π and be applicable everywhere", "ptf")
    imitate_std: bool = _f(True, "continuous sources: the cross-entropy also pulls π's σ "
                           "towards the source's; false: the source's σ is taken as at least "
                           "π's own, so imitation moves the mean and never narrows exploration",
                           "ptf")
    transfer_gate: str = _f("none", "none: Eq. (7)'s weight as it is; value: L_H only on the "
                            "steps where the active option's value Q(s, o) exceeds π's own V(s) "
                            "(imitate a source only where it is estimated to do better than π; "
                            "both in the return's units, so the gate has no scale)", "ptf",
                            choices=TRANSFER_GATES)
    source_mean_limit: float = _f(1.0, "continuous sources: the source's mean taken as at "
                                  "most this in |·| in the cross-entropy (1: as it is); below 1 "
                                  "imitation cannot push π's tanh mean into saturation, where "
                                  "the policy gradient barely moves it", "ptf")
    imitate_mean_only: bool = _f(False, "continuous sources: the cross-entropy moves π's mean "
                                 "only (π's σ held fixed in it): π takes the source's actions "
                                 "and keeps its own exploration, however wide the source's σ",
                                 "ptf")
    termination_updates: str = _f("batch", "Eq. (5) steps: one per arriving rollout batch, or "
                                  "one per transition (Alg. 1 l. 19–20, the authors)", "ptf",
                                  choices=TERMINATION_UPDATES)
    termination_batch: int = _f(0, "with --termination-updates batch: the arrived non-terminal "
                                "transitions are held until there are at least this many, and "
                                "Eq. (5) takes one step on them all (512: PTF-PPO's rate, one "
                                "step per rollout of 512; docs/TRANSFER.md, H18); 0: one step "
                                "per arriving rollout batch (ptf-a3c on pinball: 512, by --preset "
                                "default)", "ptf")
    xi: str = _f("0.001", "ξ of Eq. (5): a number; 'adaptive' (0.8 × gap of the two largest "
                 "option values, the authors' code); or 'relative' (0.001 × the mean |Q(s′, ·)|: "
                 "the paper's 0.001 in units of the option values, whatever the reward scale); or "
                 "'spread' (0.5 × the largest − the smallest option value: the options in the "
                 "upper half of their range keep running, docs/TRANSFER.md, H16)",
                 "ptf")
    option_lr: float = _f(1e-3, "Adam learning rate of the option network", "ptf")
    option_hidden: int = _f(32, "units in each hidden layer of the option network", "ptf")
    option_layers: int = _f(2, "hidden layers of the option network", "ptf")
    option_q_tanh: bool = _f(False, "option values through tanh (the authors' code)", "ptf")
    option_separate_adam: bool = _f(False, "one Adam for the option values and another for the "
                                    "terminations (the authors' code), not one for both", "ptf")
    option_batch: int = _f(32, "option-value minibatch N (Alg. 2 l. 1)", "ptf")
    replay_capacity: int = _f(1_000_000, "option replay buffer capacity", "ptf")
    learning_starts: int = _f(1000, "transitions in the buffer before option learning starts "
                              "(authors: 10000)", "ptf")
    target_update: int = _f(1000, "option updates between target-network copies", "ptf")
    double_max: bool = _f(False, "max term of Eq. (3) as Q'(s', argmax Q) (authors' code)", "ptf")
    option_update_ratio: float = _f(1.0, "at most this many option-value updates per arriving "
                                    "transition (Alg. 1 l. 19: one per step)", "ptf")
    option_queue_size: int = _f(256, "rollout batches the learner's queue holds; a full queue "
                                "drops the batch (never blocks a worker)", "ptf")
    option_kernel: str = _f("numba", "the option-value (Alg. 2) and termination (Eq. (5)) steps: "
                            "numba, one compiled function each for the paper's option network "
                            "(others, and --double-max, take numpy's), or numpy", "ptf",
                            choices=OPTION_KERNELS)
    learner_nice: int = _f(0, "niceness (0–19) of the option learner process; higher lets the "
                           "workers take the CPU first when there are no spare cores", "ptf")
    epsilon_start: float = _f(1.0, "ε of the policy over options at learning start", "ptf")
    epsilon_end: float = _f(0.05, "final ε", "ptf")
    epsilon_decay: float = _f(1e-3, "ε decrement per finished episode", "ptf")
    epsilon_clock: str = _f("episodes", "what ε's decay counts: finished episodes, or budget "
                            "(the t of --transfer-clock budget: env steps scaled to 0…6000 over "
                            "--total-steps, so ε ends at 16 %% of the budget with the defaults)",
                            "ptf", choices=("episodes", "budget"))
    mask_k: float = _f(1.0, "continuous sources: a is applicable iff |a - μ| ≤ k σ", "ptf")
    self_option: bool = _f(False, "PTF: one more option, π itself: while it is active nothing is "
                           "imitated, and its value, learned from every transition, is what a "
                           "source's must beat to be chosen (docs/TRANSFER.md, H12; ptf-a3c on the grid: "
                           "true, by --preset default)", "ptf")
    execute_options: float = _f(0.0, "PTF-A3C: the share of episodes, times f(t), in which the "
                                "active option's source acts instead of π, with call-and-return "
                                "as Deep-CAPS runs it; their transitions train the option values "
                                "only, so each option's value is its own source's, not π's "
                                "(docs/TRANSFER.md, H14); 0: never, as the paper", "ptf")
    imitate_executed: bool = _f(False, "with --execute-options: π also learns from those "
                                "episodes, by λ·f(β_o, t)·L_H alone (Alg. 1 l. 18 without the "
                                "A3C terms; the absolute scale): it imitates the options as they "
                                "act (docs/TRANSFER.md, H15)", "ptf")
    mask_active: str = _f("always", "which transitions train the active option's value (Alg. 2 "
                          "l. 3): always (the authors' code: every one), or selected (only where "
                          "its source selects a, as for every other option)", "ptf",
                          choices=MASK_ACTIVE)

    # --- PPO (Schulman et al. 2017; paper Table 3 "PPO Hyperparameters") -------------------
    rollout_steps: int = _f(512, "PPO: steps per worker rollout", "ppo")
    epochs: int = _f(4, "PPO: epochs over each rollout", "ppo")
    minibatches: int = _f(4, "PPO: minibatches per epoch", "ppo")
    clip: float = _f(0.2, "PPO clip ε", "ppo")
    gae_lambda: float = _f(0.95, "PPO GAE λ", "ppo")
    ppo_entropy_coef: float = _f(0.005, "PPO entropy coefficient", "ppo")

    # --- Deep-CAPS (Li et al. 2018; paper Table 1 "CAPS Hyperparameters") ------------------
    caps_lr: float = _f(3e-4, "Deep-CAPS option-network learning rate", "caps")
    caps_replay_capacity: int = _f(200_000, "Deep-CAPS replay capacity", "caps")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "Config":
        """Rebuild from a saved dict, ignoring keys this version does not know."""
        known = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in known})

    @property
    def xi_value(self) -> float | str | None:
        """ξ as a number, None for the adaptive rule, or "relative" or "spread"."""
        if self.xi in ("relative", "spread"):
            return self.xi
        return None if self.xi == "adaptive" else float(self.xi)

    def budget_spent(self, counter) -> bool:
        """The step budget, or the episode budget if one is set, is reached (``counter(name)``)."""
        return counter(Counter.ENV_STEPS) >= self.total_steps or \
            (self.total_episodes > 0 and counter(Counter.EPISODES) >= self.total_episodes)

    def budget_share(self, counter) -> float:
        """The share of the budget spent, 0 … 1: of the steps, or of the episodes where that
        budget is set and further along."""
        share = counter(Counter.ENV_STEPS) / max(self.total_steps, 1)
        if self.total_episodes > 0:
            share = max(share, counter(Counter.EPISODES) / self.total_episodes)
        return min(share, 1.0)

    def learning_rate(self, counter) -> float:
        """The actor's and critic's Adam learning rate now (``--lr-anneal``)."""
        if self.lr_anneal == "linear":
            return self.lr * (1.0 - self.budget_share(counter))
        return self.lr

    @property
    def uses_options(self) -> bool:
        return self.algo in ("ptf-a3c", "ptf-ppo", "caps")

    def validate(self) -> None:
        """Raise ValueError with one line saying what is wrong and what is allowed."""
        if self.algo not in ALGOS:
            raise ValueError(f"--algo {self.algo!r} is unknown; allowed: {', '.join(ALGOS)}")
        if self.workers < 1:
            raise ValueError(f"--workers must be at least 1 (got {self.workers})")
        if self.serial and (self.backend != "local" or self.workers != 1):
            raise ValueError(f"--serial runs one worker in this process: it allows --backend "
                             f"local and --workers 1 only (got --backend {self.backend}, "
                             f"--workers {self.workers})")
        if self.max_procs_per_core < 0:
            raise ValueError(f"--max-procs-per-core must be ≥ 0, 0 for no limit "
                             f"(got {self.max_procs_per_core})")
        for f in fields(self):  # an inf or NaN hyper-parameter can only end in a NaN run
            value = getattr(self, f.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ValueError(f"--{f.name.replace('_', '-')} must be a finite number "
                                 f"(got {value})")
        for path in self.sources or []:
            if not os.path.isfile(path):
                raise ValueError(f"--sources: {path} is not a file (give source-policy .pt "
                                 f"files, e.g. sources/grid-G1.pt)")
        for name in ("total_steps", "t_max", "hidden", "hidden_layers", "option_hidden",
                     "option_layers", "option_batch",
                     "replay_capacity", "target_update", "rollout_steps", "epochs",
                     "minibatches", "caps_replay_capacity"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be a positive integer "
                                 f"(got {getattr(self, name)})")
        for name in ("lr", "option_lr", "caps_lr", "max_grad_norm", "checkpoint_every",
                     "log_every", "transfer_cap"):
            if not getattr(self, name) > 0:
                raise ValueError(f"--{name.replace('_', '-')} must be > 0 "
                                 f"(got {getattr(self, name)})")
        for name in ("entropy_coef", "imitation_coef", "f_decay", "learning_starts",
                     "option_update_ratio", "epsilon_decay", "mask_k", "ppo_entropy_coef",
                     "policy_snapshot_every", "log_every_steps", "source_std_floor",
                     "source_std_ceiling", "total_episodes", "std_max", "std_min",
                     "termination_batch"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be ≥ 0 "
                                 f"(got {getattr(self, name)})")
        for name in ("gamma", "gae_lambda"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"--{name.replace('_', '-')} must lie in [0, 1] "
                                 f"(got {getattr(self, name)})")
        if not 0 <= self.epsilon_end <= self.epsilon_start <= 1:
            raise ValueError("need 0 ≤ --epsilon-end ≤ --epsilon-start ≤ 1 "
                             f"(got {self.epsilon_end}, {self.epsilon_start})")
        if self.transfer_gate == "value" and self.option_q_tanh:
            raise ValueError("--transfer-gate value compares Q(s, o) with V(s) in the return's "
                             "units, and --option-q-tanh squashes Q into (-1, 1); use one of them")
        if self.self_option and self.algo not in ("ptf-a3c", "ptf-ppo"):
            raise ValueError(f"--self-option adds an option to PTF's; --algo {self.algo} has "
                             "none (allowed with ptf-a3c, ptf-ppo)")
        if not 0 <= self.execute_options <= 1:
            raise ValueError(f"--execute-options is a share of episodes: it must lie in [0, 1] "
                             f"(got {self.execute_options})")
        if self.execute_options and self.algo != "ptf-a3c":
            raise ValueError(f"--execute-options runs sources in PTF-A3C's worker; --algo "
                             f"{self.algo} has no such episodes (allowed with ptf-a3c)")
        if self.imitate_executed and not (self.execute_options and
                                          self.transfer_scale == "absolute"):
            raise ValueError("--imitate-executed needs --execute-options > 0 and --transfer-scale "
                             "absolute (a scale relative to the policy gradient is 0 where π "
                             f"did not act; got {self.execute_options}, {self.transfer_scale})")
        if self.source_std_ceiling and self.source_std_ceiling < self.source_std_floor:
            raise ValueError(f"--source-std-ceiling ({self.source_std_ceiling}) must be ≥ "
                             f"--source-std-floor ({self.source_std_floor}), or 0 for none")
        if self.std_max and self.std_min >= self.std_max:
            raise ValueError(f"--std-min ({self.std_min}) must be below --std-max "
                             f"({self.std_max}), or either 0 for none")
        if not 0 < self.source_mean_limit <= 1:
            raise ValueError(f"--source-mean-limit must lie in (0, 1] (got {self.source_mean_limit})")
        if not 0 < self.clip < 1:
            raise ValueError(f"--clip must lie in (0, 1) (got {self.clip})")
        if not 0 <= self.learner_nice <= 19:
            raise ValueError(f"--learner-nice must lie in 0..19 (got {self.learner_nice})")
        if self.option_queue_size < 1:
            raise ValueError(f"--option-queue-size must be ≥ 1 (got {self.option_queue_size})")
        if self.xi not in ("adaptive", "relative", "spread"):
            try:
                float(self.xi)
            except ValueError:
                raise ValueError(f"--xi must be a number, 'adaptive', 'relative' or 'spread' "
                                 f"(got {self.xi!r})") from None
        for name, allowed in (("transfer_weight", TRANSFER_WEIGHTS),
                              ("transfer_clock", TRANSFER_CLOCKS), ("activation", ACTIVATIONS),
                              ("transfer_scale", TRANSFER_SCALES), ("preset", PRESETS),
                              ("transfer_gate", TRANSFER_GATES),
                              ("log_prob_of", LOG_PROB_OF), ("lr_anneal", LR_ANNEALS),
                              ("epsilon_clock", ("episodes", "budget")),
                              ("mask_active", MASK_ACTIVE),
                              ("termination_updates", TERMINATION_UPDATES),
                              ("option_kernel", OPTION_KERNELS)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"--{name.replace('_', '-')} {getattr(self, name)!r} is "
                                 f"unknown; allowed: {', '.join(allowed)}")

    def check_run_folder(self) -> None:
        """ValueError (one line) unless ``--logdir/--run-name`` can be a new run's folder.

        Checked before anything starts, and only for a new run: a resumed run stays in its own
        folder, whatever its saved ``logdir`` says.
        """
        name = self.run_name
        if name is not None and (name in ("", ".", "..") or "\0" in name or any(
                sep and sep in name for sep in (os.sep, os.altsep, "/"))):
            raise ValueError(f"--run-name {name!r} must be a plain folder name (no '/', not "
                             f"'.' or '..'): the run folder is --logdir/RUN_NAME")
        logdir = os.path.abspath(self.logdir)
        if os.path.exists(logdir) and not os.path.isdir(logdir):
            raise ValueError(f"--logdir {self.logdir} is a file; give a folder (the parent of "
                             f"the run folders, created if missing)")
        existing = logdir
        while not os.path.lexists(existing):
            existing = os.path.dirname(existing)
        if not os.path.isdir(existing):
            raise ValueError(f"--logdir {self.logdir} cannot be created: {existing} is not a "
                             f"folder")
        if not os.access(existing, os.W_OK | os.X_OK):
            raise ValueError(f"--logdir {self.logdir} cannot be "
                             f"{'written' if existing == logdir else 'created'}: no write "
                             f"permission in {existing}")


def config_fields():
    """(name, default, type, metadata) of every field, for building the command line."""
    for f in fields(Config):
        default = f.default_factory() if f.default is MISSING else f.default
        yield f.name, default, f.type, f.metadata
