"""The named-task table: every source and target task of the paper's experiments (Sec. 5).

The ``g`` targets are our reading of the paper's text ("g is close to G1; g′ is far from every
source"); the paper's layout figure is not available (docs/DESIGN.md, "Named tasks").
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import gymnasium as gym


@dataclass(frozen=True)
class Task:
    """One named task: which registered env, with which keyword arguments."""

    name: str
    env_id: str
    kwargs: dict = field(default_factory=dict)
    role: str = "target"  # "source" or "target"
    domain: str = ""  # "grid", "pinball" or "reacher"

    def make(self, **overrides) -> gym.Env:
        """Build the env; ``overrides`` replace or extend the task's keyword arguments."""
        return gym.make(self.env_id, **{**self.kwargs, **overrides})


def _grid(name, goal, layout="W", role="target"):
    return Task(name, "ptf/GridWorld-v0", {"layout": layout, "goal": goal}, role, "grid")


def _pinball(name, goal, start=None, role="target"):
    return Task(name, "ptf/Pinball-v0", {"goal": goal, "start": start}, role, "pinball")


def _reacher(name, angle, radius, size, role="target"):
    kwargs = {"target_angle": angle, "target_radius": radius, "target_size": size}
    return Task(name, "ptf/Reacher-v0", kwargs, role, "reacher")


_ALL = [
    _grid("grid-G1", (3, 18), role="source"),
    _grid("grid-G2", (21, 18), role="source"),
    _grid("grid-G3", (3, 2), role="source"),
    _grid("grid-G4", (14, 1), role="source"),
    _grid("grid-g", (5, 17)),
    _grid("grid-gprime", (15, 9)),
    _grid("grid-Wprime-gprime", (15, 9), layout="W_prime"),
    _pinball("pinball-G1", (0.9, 0.2), start=(0.6, 0.4), role="source"),
    _pinball("pinball-G2", (0.9, 0.9), start=(0.6, 0.4), role="source"),
    _pinball("pinball-G3", (0.2, 0.9), start=(0.6, 0.4), role="source"),
    _pinball("pinball-g", (0.95, 0.05)),
    _pinball("pinball-gprime", (0.1, 0.1)),
    _reacher("reacher-R1", 0.75 * math.pi, 0.15, 0.025, role="source"),
    _reacher("reacher-R2", 0.25 * math.pi, 0.15, 0.035, role="source"),
    _reacher("reacher-R3", 1.25 * math.pi, 0.15, 0.04, role="source"),
    _reacher("reacher-R4", 1.75 * math.pi, 0.15, 0.06, role="source"),
    _reacher("reacher-T", 0.75 * math.pi, 0.15, 0.015),
]

TASKS: dict[str, Task] = {t.name: t for t in _ALL}

#: The source tasks of each domain, in the order their policies become options.
SOURCE_TASKS: dict[str, list[str]] = {
    d: [t.name for t in _ALL if t.domain == d and t.role == "source"]
    for d in ("grid", "pinball", "reacher")
}

#: The task ``launch.py --env DOMAIN`` runs when no ``--task`` is given: the authors' targets.
DEFAULT_TARGET: dict[str, str] = {
    "grid": "grid-gprime",
    "pinball": "pinball-gprime",
    "reacher": "reacher-T",
}


def task_names() -> list[str]:
    return list(TASKS)


def get_task(name: str) -> Task:
    """The task called ``name``; a ``ValueError`` that lists the names if there is none."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(
            f"unknown task {name!r}; allowed: {', '.join(TASKS)}"
        ) from None


def make_task(name: str, **overrides) -> gym.Env:
    """``gym.make`` the named task, with keyword ``overrides`` (e.g. ``goal=(7, 3)``)."""
    return get_task(name).make(**overrides)
