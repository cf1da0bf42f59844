"""``ptf/Reacher-v0``: dm_control's two-link reacher with a target of chosen place and size (Sec. 5.3).

The physics is dm_control's own ``reacher.xml`` (control step = one 0.02 s physics step, as in
``dm_control.suite.reacher``); the episode start is dm_control's, drawn from the env's RNG. The
env steps the physics directly instead of going through ``control.Environment``: that skips the
per-step ``OrderedDict`` and ``TimeStep`` building, and the numbers are the same (the tests and
docs/ compare them).
"""
from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
from dm_control.suite import base
from dm_control.suite import reacher as dm_reacher
from dm_control.suite.utils import randomizers
from gymnasium import spaces

#: The target's distance from the arena centre is at most this (dm_control's range).
MAX_TARGET_RADIUS = 0.2
#: The authors' code ran 250-step episodes; ``reward="dense_steps"`` truncates there itself,
#: because the registration's TimeLimit (1000) is the paper's and is fixed.
DENSE_EPISODE_STEPS = 250
REWARDS = ("paper", "dense_steps")
RENDER_MODES = (None, "rgb_array")
RENDER_SIZE = 240
# A start with the finger already on the target is re-drawn; this many draws in a row all
# landing on it would mean the target covers the whole reachable disc.
_MAX_START_DRAWS = 1000


class PlacedTargetReacher(dm_reacher.Reacher):
    """dm_control's ``Reacher`` task with the target at ``(r·sin a, r·cos a)`` and radius ``size``."""

    def __init__(self, target_angle, target_radius, target_size, random=None):
        super().__init__(target_size=target_size, random=random)
        # Same axis order as dm_control's own random target: x = r·sin, y = r·cos.
        self._target_x = target_radius * math.sin(target_angle)
        self._target_y = target_radius * math.cos(target_angle)

    def initialize_episode(self, physics):
        """Fixed target, then dm_control's joint randomisation."""
        physics.named.model.geom_size["target", 0] = self._target_size
        physics.named.model.geom_pos["target", "x"] = self._target_x
        physics.named.model.geom_pos["target", "y"] = self._target_y
        randomizers.randomize_limited_and_rotational_joints(physics, self.random)
        # Skip Reacher.initialize_episode: it would draw a random target over ours.
        base.Task.initialize_episode(self, physics)


def _finite(name, value):
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return value


class ReacherEnv(gym.Env):
    """The PTF reacher (paper Sec. 5.3): +1 and termination when the finger touches the target sphere."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(
        self,
        target_angle: float = 0.75 * math.pi,
        target_radius: float = 0.15,
        target_size: float = 0.015,
        reward: str = "paper",
        render_mode: str | None = None,
    ):
        target_angle = _finite("target_angle", target_angle)
        target_radius = _finite("target_radius", target_radius)
        target_size = _finite("target_size", target_size)
        if target_size <= 0:
            raise ValueError(f"target_size must be > 0, got {target_size}")
        if not 0 <= target_radius <= MAX_TARGET_RADIUS:
            raise ValueError(
                f"target_radius must be in [0, {MAX_TARGET_RADIUS}] (the arm's reach), "
                f"got {target_radius}"
            )
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}, got {reward!r}")
        if render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be one of {RENDER_MODES}, got {render_mode!r}")

        self.target_angle = target_angle
        self.target_radius = target_radius
        self.target_size = target_size
        self.reward_mode = reward
        self.render_mode = render_mode
        self._episode_cap = DENSE_EPISODE_STEPS if reward == "dense_steps" else None

        self.physics = dm_reacher.Physics.from_xml_string(*dm_reacher.get_model_and_assets())
        # Seeded from self.np_random at every reset, never on its own.
        self.task = PlacedTargetReacher(
            target_angle, target_radius, target_size, random=np.random.RandomState(0)
        )

        model, data = self.physics.model, self.physics.data
        self._target_id = model.name2id("target", "geom")
        self._finger_id = model.name2id("finger", "geom")
        # dm_control's reward and finger_to_target_dist: centre distance against the radii sum.
        self.reach_distance = target_size + float(model.geom_size[self._finger_id, 0])
        # Views into mjData, valid for the physics' lifetime; caching them saves per-step lookups.
        self._qpos, self._qvel = data.qpos, data.qvel
        self._ctrl, self._geom_xpos = data.ctrl, data.geom_xpos
        self._steps = 0

        self.observation_space = spaces.Box(-np.inf, np.inf, (6,), np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)

    def finger_to_target_dist(self) -> float:
        """Distance between the finger's and the target's centres in the plane (dm_control's)."""
        t, f = self._geom_xpos[self._target_id], self._geom_xpos[self._finger_id]
        return math.hypot(t[0] - f[0], t[1] - f[1])

    def _observation(self) -> np.ndarray:
        t, f = self._geom_xpos[self._target_id], self._geom_xpos[self._finger_id]
        obs = np.empty(6, np.float32)
        obs[0:2] = self._qpos
        obs[2] = t[0] - f[0]  # to_target = target − finger, as dm_control
        obs[3] = t[1] - f[1]
        obs[4:6] = self._qvel
        return obs

    def reset(self, *, seed=None, options=None):
        """dm_control's episode start from ``self.np_random``; re-drawn while the finger is on the target."""
        super().reset(seed=seed)
        self.task.random.seed(int(self.np_random.integers(2**32)))
        for _ in range(_MAX_START_DRAWS):
            with self.physics.reset_context():
                self.task.initialize_episode(self.physics)
            if self.finger_to_target_dist() > self.reach_distance:
                break
        else:
            raise RuntimeError("could not draw a start with the finger off the target")
        self._steps = 0
        return self._observation(), {"is_success": False}

    def step(self, action):
        """One 0.02 s control step; reward +1 and end on touching the target."""
        ctrl = self._ctrl
        ctrl[:] = action
        np.clip(ctrl, -1.0, 1.0, out=ctrl)
        self.physics.step()
        self._steps += 1
        hit = self.finger_to_target_dist() <= self.reach_distance
        # With no margin, dm_control's rewards.tolerance is exactly this indicator.
        reward = 1.0 if hit else 0.0
        if self._episode_cap is None:
            terminated, truncated = hit, False
        else:
            terminated, truncated = False, self._steps >= self._episode_cap
        return self._observation(), reward, terminated, truncated, {"is_success": hit}

    def render(self):
        """An RGB image from the fixed overhead camera (MuJoCo offscreen, ``MUJOCO_GL``)."""
        if self.render_mode is None:
            gym.logger.warn('render() called with render_mode=None; use render_mode="rgb_array"')
            return None
        return self.physics.render(RENDER_SIZE, RENDER_SIZE, camera_id=0)

    def close(self):
        """Release the offscreen rendering contexts, if any were made (render() remakes them)."""
        physics = getattr(self, "physics", None)
        if physics is not None and physics._contexts:
            with physics._contexts_lock:
                physics._free_rendering_contexts()
