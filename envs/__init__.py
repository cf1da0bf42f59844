"""The three PTF domains as Gymnasium environments (numpy; dm_control for the reacher; no torch).

``import envs`` registers ``ptf/GridWorld-v0``, ``ptf/Pinball-v0`` and ``ptf/Reacher-v0``
(the paper's Sec. 5.1–5.3, as the authors' code ran them; docs/DESIGN.md gives the choices
the paper leaves open). The named tasks live in :mod:`envs.tasks`.
"""
import os

import gymnasium as gym

# The reacher renders offscreen; EGL works headless. A user's own choice wins.
os.environ.setdefault("MUJOCO_GL", "egl")

_REGISTRATIONS = {
    "ptf/GridWorld-v0": ("envs.gridworld:GridWorldEnv", 100),
    "ptf/Pinball-v0": ("envs.pinball:PinballEnv", 500),
    "ptf/Reacher-v0": ("envs.reacher:ReacherEnv", 1000),
}

for _id, (_entry, _steps) in _REGISTRATIONS.items():
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=_entry, max_episode_steps=_steps)

from envs.tasks import TASKS, Task, make_task, task_names  # noqa: E402

__all__ = ["TASKS", "Task", "make_task", "task_names"]
