"""Named sets of defaults (``--preset``): the paper's text, and what its authors actually ran.

A preset fills in the fields a run does not set; explicit flags always win. The resolved values,
and the preset's name, are what the run records (its checkpoint, the TensorBoard text table,
``config.json`` in the run folder). docs/PRESETS.md gives each value with where it comes from.

- ``paper``: the paper's text, literally (its Sec. 4 and the appendix's Tables 1–4; Alg. 1 with
  λ = 1 since it writes no λ). These are the ``Config`` field defaults.
- ``default``: the paper's, and for PTF-A3C on the three domains (PTF-PPO on pinball) the
  configuration that transferred best in this project's experiments (docs/TRANSFER.md, "The
  default"): π itself as an option on the grid, the relative scale with the primitive policies
  among the options on pinball (for PTF-A3C with λ = 0.3, f on the budget clock, one
  termination step per 512 transitions and the learning rate 2e-3 annealed to 0), the authors'
  configuration on reacher.
- ``authors``: the authors' published commands and code, per domain, as far as each setting can
  be expressed here (docs/PRESETS.md lists each, and what is left out).
"""
from __future__ import annotations

from a3c_ptf.config import PRESETS, Config

#: The paper's text for every field where the project's default may differ from it.
PAPER = {
    "imitation_coef": 1.0, "transfer_scale": "absolute", "transfer_weight": "ptf",
    "transfer_clock": "episodes", "f_decay": 0.001, "xi": "0.001", "double_max": False,
    "source_std_floor": 0.0, "source_std_ceiling": 0.0, "imitate_std": True,
    "imitate_mean_only": False, "source_mean_limit": 1.0, "transfer_gate": "none", "termination_updates": "batch",
    "termination_batch": 0,
    "learning_starts": 1000, "hidden": 64, "hidden_layers": 2, "option_hidden": 32,
    "option_layers": 2, "activation": "relu", "log_prob_of": "sampled", "reward": None,
    "option_q_tanh": False, "option_separate_adam": False, "std_max": 0.0, "std_min": 0.0,
    "lr_anneal": "none",
}

#: The authors' settings shared by every domain (PTF-A3C).
_AUTHORS_COMMON = {
    "transfer_scale": "absolute", "transfer_weight": "time",  # f(t) with no (1 − β) factor
    "transfer_clock": "episodes", "f_decay": 0.0005, "xi": "adaptive", "double_max": True,
    "learning_starts": 10_000, "termination_updates": "transition", "option_hidden": 20,
    "option_layers": 1, "hidden_layers": 1, "activation": "relu6", "source_std_floor": 0.0,
    "source_std_ceiling": 0.0, "imitate_std": True, "imitate_mean_only": False, "source_mean_limit": 1.0,
    "transfer_gate": "none", "option_q_tanh": True, "std_max": 0.0, "std_min": 0.0,
    "option_separate_adam": True, "lr_anneal": "none",
}
_AUTHORS = {
    "grid": {"imitation_coef": 0.001, "ppo_imitation_coef": 1.0, "option_lr": 1e-3,
             "hidden": 100, "lr": 3e-4, "entropy_coef": 1e-4, "log_prob_of": "sampled",
             "total_episodes": 20_000, "total_steps": 2_000_000},
    "pinball": {"reward": "sparse", "imitation_coef": 0.0005, "ppo_imitation_coef": 0.01,
                "option_lr": 3e-4, "hidden": 100, "lr": 3e-4, "entropy_coef": 1e-4,
                "log_prob_of": "clipped", "total_episodes": 20_000, "total_steps": 10_000_000},
    "reacher": {"imitation_coef": 0.001, "ppo_imitation_coef": 0.001, "option_lr": 3e-4,
                "hidden": 256, "lr": 1e-4, "entropy_coef": 3e-4, "option_batch": 16,
                "epsilon_decay": 1e-2, "log_prob_of": "clipped", "total_episodes": 10_000,
                "total_steps": 10_000_000},
}


#: The budget fields of the authors' preset, which the default leaves to the run.
_BUDGETS = ("total_episodes", "total_steps")


#: What rounds 10 and 17 added to PTF-A3C's pinball default (docs/TRANSFER.md, findings 62, 72
#: and 73): one Eq. (5) step per 512 transitions (PTF-PPO's rate), so that β of the active
#: option does not run to 1 and close f(β_o, t); f on the budget clock; a smaller share of the
#: relative scale; and a learning rate of 2e-3 falling linearly to 0 at the budget's end, with
#: which the default climbs sooner and ends higher on both pinball tasks (A3C annealed from
#: 6e-4 or 1e-3 does worse than at the paper's constant 3e-4).
PINBALL_PTF_A3C = {"termination_batch": 512, "transfer_clock": "budget", "imitation_coef": 0.3,
                   "lr": 2e-3, "lr_anneal": "linear"}


def _default_ptf(domain: str | None, algo: str) -> dict:
    """PTF's measured best per domain (docs/TRANSFER.md, "The default"): PTF-A3C on the three
    domains (grid: finding 47; pinball: 62; reacher: 42, 55), PTF-PPO on pinball (finding 54)."""
    if domain == "pinball" and algo in ("ptf-a3c", "ptf-ppo"):
        from a3c_ptf.source_files import default_source_paths, primitive_source_paths
        return {"transfer_scale": "relative",
                "sources": [str(p) for p in default_source_paths(domain)
                            + primitive_source_paths(domain)],
                **(PINBALL_PTF_A3C if algo == "ptf-a3c" else {})}
    if algo != "ptf-a3c":
        return {}
    if domain == "grid":
        return {"self_option": True}
    if domain == "reacher":
        values = preset_values("authors", domain, "ptf-a3c")
        return {k: v for k, v in values.items() if k not in _BUDGETS}
    return {}


def preset_values(preset: str, domain: str | None, algo: str) -> dict:
    """The Config fields ``preset`` sets for a run of ``algo`` on ``domain`` (None: a Gym id)."""
    if preset not in PRESETS:
        raise ValueError(f"--preset {preset!r} is unknown; allowed: {', '.join(PRESETS)}")
    if preset == "default":
        return _default_ptf(domain, algo)
    if preset == "paper":
        return dict(PAPER)
    values = dict(_AUTHORS_COMMON)
    per_domain = dict(_AUTHORS.get(domain, {}))
    ppo_coef = per_domain.pop("ppo_imitation_coef", None)
    values.update(per_domain)
    if algo == "ptf-ppo" and ppo_coef is not None:
        values["imitation_coef"] = ppo_coef
    if domain != "pinball":
        values.pop("reward", None)
    return values


def resolve(given: dict) -> Config:
    """The run's Config: ``given`` (the explicit flags) over the preset's values over the defaults."""
    probe = Config(**given)
    values = preset_values(probe.preset, _domain(probe), probe.algo)
    return Config(**{**values, **given})


def _domain(config: Config) -> str | None:
    """grid / pinball / reacher from --task or --env; None for a Gymnasium id (or a bad task,
    which the run then reports in one line)."""
    from envs.tasks import DEFAULT_TARGET, TASKS

    if config.task is not None:
        task = TASKS.get(config.task)
        return task.domain if task is not None else None
    env = config.env or "pinball"
    return env if env in DEFAULT_TARGET else None
