"""Continuous Pinball ``ptf/Pinball-v0`` (Konidaris & Barto, as the PTF authors ran it; Sec. 5.2).

The ball state lives in four Python floats and each polygon edge is a precomputed tuple, so a
step (20 sub-steps of collision tests) runs without numpy: the A3C workers step this env millions
of times, and numpy on 4-vectors costs about ten times more than the arithmetic itself.

State attributes of the unwrapped env (tests and tools may set them between steps):
``x``, ``y`` (ball centre) and ``xdot``, ``ydot`` (ball velocity), all Python floats.
"""
from __future__ import annotations

import functools
import math
import numbers
import os
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

DATA_DIR = Path(__file__).parent / "data"
DEFAULT_CONFIG = DATA_DIR / "pinball_ptf.cfg"

SUBSTEPS = 20  # sub-steps per step, each moving v · r / 20 (the authors' code)
IMPULSE_SCALE = 5.0  # v += a / 5
MAX_VELOCITY = 2.0  # each velocity component clipped to [−2, 2] after the impulse
MAX_SPEED = 2.0 * math.sqrt(2.0)  # a reflection keeps the speed but may put it in one component
DRAG = 0.995
APPROACH_ANGLE = math.pi / 1.99  # an edge is hit only if the ball is not moving away from it
GOAL_RADIUS = 0.04
START_GRID = tuple(k / 100 for k in range(1, 100))  # 0.01 … 0.99, the random start's grid
OVERLAP_FRACTIONS = (0.25, 0.5, 0.75, 1.0)  # the points b + (±f r, ±f r) of the overlap test
REWARDS = ("paper", "sparse")
RENDER_SIZE = 400
_TWO_PI = 2.0 * math.pi

_COLOURS = {
    "free": (240, 240, 240),
    "obstacle": (60, 60, 70),
    "goal": (220, 60, 50),
    "ball": (40, 90, 210),
}


@dataclass(frozen=True)
class PinballConfig:
    """A parsed pinball configuration file (the authors' format)."""

    ball_radius: float
    target: tuple[float, float]
    target_radius: float
    start: tuple[float, float] | None
    polygons: tuple[tuple[tuple[float, float], ...], ...]


def load_config(path: str | os.PathLike | None = None) -> PinballConfig:
    """Read ``ball r`` / ``target x y radius`` / ``start x y`` / ``polygon x1 y1 …`` lines."""
    path = DEFAULT_CONFIG if path is None else path
    if not isinstance(path, (str, os.PathLike)):
        raise ValueError(f"config must be the path of a pinball config file; got {path!r}")
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"config file {str(path)!r} cannot be read: {err}") from None
    radius = target = start = None
    polygons = []
    for lineno, line in enumerate(text.splitlines(), 1):
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        key, args = words[0], words[1:]
        try:
            nums = [float(w) for w in args]
        except ValueError:
            raise ValueError(f"config {str(path)!r} line {lineno}: non-numeric value") from None
        if not all(math.isfinite(v) for v in nums):
            raise ValueError(f"config {str(path)!r} line {lineno}: non-finite value")
        if key == "ball" and len(nums) == 1 and nums[0] > 0:
            radius = nums[0]
        elif key == "target" and len(nums) == 3 and nums[2] > 0:
            target = (nums[0], nums[1], nums[2])
        elif key == "start" and len(nums) == 2:
            start = (nums[0], nums[1])
        elif key == "polygon" and len(nums) >= 6 and len(nums) % 2 == 0:
            polygons.append(tuple(zip(nums[0::2], nums[1::2])))
        else:
            raise ValueError(
                f"config {str(path)!r} line {lineno}: expected 'ball r>0', 'target x y radius>0', "
                f"'start x y' or 'polygon x1 y1 x2 y2 x3 y3 …'; got {line.strip()!r}"
            )
    if radius is None or target is None or not polygons:
        raise ValueError(
            f"config {str(path)!r} must hold a 'ball' line, a 'target' line and at least one "
            "'polygon' line"
        )
    return PinballConfig(radius, target[:2], target[2], start, tuple(polygons))


def points_in_polygon(px: np.ndarray, py: np.ndarray, polygon) -> np.ndarray:
    """Even–odd (crossing-number) test of many points against one polygon (the random start's test)."""
    px = np.asarray(px, dtype=np.float64)
    py = np.asarray(py, dtype=np.float64)
    inside = np.zeros(np.broadcast(px, py).shape, dtype=bool)
    n = len(polygon)
    for i in range(n):
        xi, yi = polygon[i]
        xj, yj = polygon[i - 1]
        crosses = (yi > py) != (yj > py)
        if yj == yi:
            continue  # a horizontal edge is never crossed by the horizontal ray
        x_cross = (xj - xi) * (py - yi) / (yj - yi) + xi
        inside ^= crosses & (px < x_cross)
    return inside


def point_in_polygon(x: float, y: float, polygon) -> bool:
    """Even–odd test of one point; the same rule as :func:`points_in_polygon`."""
    return bool(points_in_polygon(np.float64(x), np.float64(y), polygon))


def ball_overlaps(x: float, y: float, radius: float, polygons) -> bool:
    """The start's overlap test: centre or any of b + (±f r, ±f r), f ∈ {¼,½,¾,1}, inside a polygon."""
    return bool(_overlap_mask(np.array([x]), np.array([y]), radius, polygons)[0])


def _overlap_mask(xs: np.ndarray, ys: np.ndarray, radius: float, polygons) -> np.ndarray:
    offsets = [(0.0, 0.0)] + [
        (sx * f * radius, sy * f * radius)
        for f in OVERLAP_FRACTIONS
        for sx in (1.0, -1.0)
        for sy in (1.0, -1.0)
    ]
    px = xs[:, None] + np.array([o[0] for o in offsets])[None, :]
    py = ys[:, None] + np.array([o[1] for o in offsets])[None, :]
    hit = np.zeros(px.shape, dtype=bool)
    for polygon in polygons:
        hit |= points_in_polygon(px, py, polygon)
    return hit.any(axis=1)


@functools.lru_cache(maxsize=16)
def _free_grid_starts(radius: float, polygons) -> tuple[tuple[float, float], ...]:
    """Grid points (0.01 … 0.99)² where the ball overlaps no obstacle; cached per map."""
    xs, ys = np.meshgrid(np.array(START_GRID), np.array(START_GRID), indexing="ij")
    xs, ys = xs.ravel(), ys.ravel()
    free = ~_overlap_mask(xs, ys, radius, polygons)
    # Keep the exact grid floats k/100 (not the numpy copies) so starts print as 0.37, not 0.37000…1.
    return tuple((float(x), float(y)) for x, y, ok in zip(xs, ys, free) if ok)


@functools.lru_cache(maxsize=4)
def _obstacle_image_mask(polygons, size: int) -> np.ndarray:
    """Pixels (row 0 = top, y = 1) whose centre lies inside some polygon; computed once per map."""
    centres = (np.arange(size) + 0.5) / size
    px, py = np.meshgrid(centres, centres[::-1])
    mask = np.zeros((size, size), dtype=bool)
    for polygon in polygons:
        mask |= points_in_polygon(px, py, polygon)
    mask.setflags(write=False)
    return mask


def _edge_table(polygon):
    """Per polygon: (min x, max x, min y, max y, edges), each edge (x1, y1, dx, dy, |d|², nx, ny)."""
    xs = [p[0] for p in polygon]
    ys = [p[1] for p in polygon]
    edges = []
    for i in range(len(polygon)):
        x1, y1 = polygon[i]
        x2, y2 = polygon[(i + 1) % len(polygon)]  # the closing edge is implicit in the file
        dx, dy = x2 - x1, y2 - y1
        length2 = dx * dx + dy * dy
        if length2 == 0.0:
            continue  # a repeated vertex is no edge
        length = math.sqrt(length2)
        edges.append((x1, y1, dx, dy, length2, -dy / length, dx / length))
    return (min(xs), max(xs), min(ys), max(ys), tuple(edges))


def _approaching(ux: float, uy: float, vx: float, vy: float) -> bool:
    """Angle between (c − b) = (ux, uy) and v is ≤ π/1.99 (the authors' rule).

    Computed from the two atan2 directions, so a zero vector counts as pointing along +x, which
    keeps the rule defined when the ball is at rest or its centre lies on the edge.
    """
    angle = math.atan2(vy, vx) - math.atan2(uy, ux)
    if angle < 0.0:
        angle += _TWO_PI
    if angle > math.pi:
        angle = _TWO_PI - angle
    return angle <= APPROACH_ANGLE


def _pair(value, name: str) -> tuple[float, float]:
    ok = (
        isinstance(value, (tuple, list, np.ndarray))
        and len(value) == 2
        and all(isinstance(v, numbers.Real) and math.isfinite(float(v)) for v in value)
    )
    if not ok:
        raise ValueError(f"{name} must be a pair (x, y) of finite numbers; got {value!r}")
    return float(value[0]), float(value[1])


class PinballEnv(gym.Env):
    """``ptf/Pinball-v0``: guide a ball through polygons to a target circle (paper Sec. 5.2)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(self, config=None, goal=None, start=None, reward="paper", render_mode=None):
        if reward not in REWARDS:
            raise ValueError(f"reward must be one of {REWARDS}; got {reward!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array'; got {render_mode!r}")
        self.config = load_config(config)
        self.reward_type = reward
        self.render_mode = render_mode
        self.radius = self.config.ball_radius
        polygons = self.config.polygons

        goal = self.config.target if goal is None else _pair(goal, "goal")
        if not (0.0 <= goal[0] <= 1.0 and 0.0 <= goal[1] <= 1.0):
            raise ValueError(f"goal must lie in [0, 1]²; got {goal}")
        if any(point_in_polygon(goal[0], goal[1], p) for p in polygons):
            raise ValueError(f"goal {goal} lies inside an obstacle; it must be in free space")
        self.goal = goal
        self.goal_radius = GOAL_RADIUS  # the target radius stays 0.04 for every goal

        if start is not None:
            start = _pair(start, "start")
            if not (0.0 <= start[0] <= 1.0 and 0.0 <= start[1] <= 1.0):
                raise ValueError(f"start must lie in [0, 1]²; got {start}")
            if ball_overlaps(start[0], start[1], self.radius, polygons):
                raise ValueError(
                    f"start {start}: the ball (radius {self.radius}) overlaps an obstacle; "
                    "it must lie in free space"
                )
            if self._in_goal(*start):
                raise ValueError(f"start {start} lies inside the goal circle")
        self.start = start
        self._free_starts = tuple(
            s for s in _free_grid_starts(self.radius, polygons) if not self._in_goal(*s)
        )
        self._polygons = tuple(_edge_table(p) for p in polygons)

        self.observation_space = spaces.Box(
            low=np.array([0.0, 0.0, -MAX_SPEED, -MAX_SPEED], dtype=np.float32),
            high=np.array([1.0, 1.0, MAX_SPEED, MAX_SPEED], dtype=np.float32),
            dtype=np.float32,
        )
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.x, self.y, self.xdot, self.ydot = 0.5, 0.5, 0.0, 0.0

    def _in_goal(self, x: float, y: float) -> bool:
        dx, dy = x - self.goal[0], y - self.goal[1]
        return dx * dx + dy * dy < self.goal_radius * self.goal_radius

    def _obs(self) -> np.ndarray:
        # Only a terminal position can lie outside [0, 1] (no bounds reset then), and the speed
        # bound can be passed by rounding alone: clamp the observation, never the state.
        x = 0.0 if self.x < 0.0 else (1.0 if self.x > 1.0 else self.x)
        y = 0.0 if self.y < 0.0 else (1.0 if self.y > 1.0 else self.y)
        xd = -MAX_SPEED if self.xdot < -MAX_SPEED else min(self.xdot, MAX_SPEED)
        yd = -MAX_SPEED if self.ydot < -MAX_SPEED else min(self.ydot, MAX_SPEED)
        return np.array((x, y, xd, yd), dtype=np.float32)

    def set_state(self, x: float, y: float, xdot: float = 0.0, ydot: float = 0.0) -> np.ndarray:
        """Place the ball (no validity check; for tests and tools) and return its observation."""
        self.x, self.y, self.xdot, self.ydot = float(x), float(y), float(xdot), float(ydot)
        return self._obs()

    def reset(self, *, seed=None, options=None):
        """The fixed start, or a uniform free 0.01-grid point outside the goal; v = 0."""
        super().reset(seed=seed)
        if self.start is not None:
            self.x, self.y = self.start
        else:
            self.x, self.y = self._free_starts[int(self.np_random.integers(len(self._free_starts)))]
        self.xdot = self.ydot = 0.0
        return self._obs(), {"is_success": False}

    def step(self, action):
        """One step: impulse, 20 collision sub-steps with the goal test, drag, bounds."""
        ax = float(action[0])
        ay = float(action[1])
        ax = -1.0 if ax < -1.0 else (1.0 if ax > 1.0 else ax)
        ay = -1.0 if ay < -1.0 else (1.0 if ay > 1.0 else ay)
        xd = self.xdot + ax / IMPULSE_SCALE
        yd = self.ydot + ay / IMPULSE_SCALE
        xd = -MAX_VELOCITY if xd < -MAX_VELOCITY else (MAX_VELOCITY if xd > MAX_VELOCITY else xd)
        yd = -MAX_VELOCITY if yd < -MAX_VELOCITY else (MAX_VELOCITY if yd > MAX_VELOCITY else yd)
        x, y = self.x, self.y
        r = self.radius
        r2 = r * r
        h = r / SUBSTEPS
        gx, gy = self.goal
        g2 = self.goal_radius * self.goal_radius

        # Collisions keep the speed, so within this step the ball stays within 21 sub-moves of
        # where it starts: only polygons whose box meets that reach can be hit. This prefilter
        # changes no outcome; the per-sub-step box test below is the authors' own.
        reach = r + (SUBSTEPS + 1) * h * math.sqrt(xd * xd + yd * yd) + 1e-9
        near = [
            p for p in self._polygons
            if p[0] <= x + reach and p[1] >= x - reach and p[2] <= y + reach and p[3] >= y - reach
        ]

        terminated = False
        for j in range(SUBSTEPS):
            x += xd * h
            y += yd * h
            if near:
                n_hit = 0
                new_xd, new_yd = xd, yd
                for minx, maxx, miny, maxy, edges in near:
                    if x - r > maxx or x + r < minx or y - r > maxy or y + r < miny:
                        continue
                    n_edges = 0
                    for x1, y1, ex, ey, length2, nx, ny in edges:
                        t = ((x - x1) * ex + (y - y1) * ey) / length2
                        t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
                        ux = x1 + t * ex - x
                        uy = y1 + t * ey - y
                        if ux * ux + uy * uy <= r2 and _approaching(ux, uy, xd, yd):
                            n_edges += 1
                            hit_nx, hit_ny = nx, ny
                    if n_edges:
                        n_hit += 1
                        # Effects use the pre-collision velocity (xd, yd), never new_xd/new_yd.
                        if n_edges >= 2:  # a corner
                            new_xd, new_yd = -xd, -yd
                        else:  # specular reflection v − 2 (v·n) n
                            dot2 = 2.0 * (xd * hit_nx + yd * hit_ny)
                            new_xd, new_yd = xd - dot2 * hit_nx, yd - dot2 * hit_ny
                if n_hit == 1:
                    xd, yd = new_xd, new_yd
                    if j == SUBSTEPS - 1:
                        # "Move one more sub-step": one extra p += v·r/20 with the post-collision
                        # velocity, so the ball does not end the step inside the wall it just hit.
                        # No new collision test; the goal test below sees the moved position.
                        x += xd * h
                        y += yd * h
                elif n_hit >= 2:
                    xd, yd = -xd, -yd
            dx = x - gx
            dy = y - gy
            if dx * dx + dy * dy < g2:
                terminated = True  # ends the step at once: no further sub-steps, drag or bounds
                break

        if not terminated:
            xd *= DRAG
            yd *= DRAG
            if x > 1.0:
                x = 0.95
            elif x < 0.0:
                x = 0.05
            if y > 1.0:
                y = 0.95
            elif y < 0.0:
                y = 0.05
        self.x, self.y, self.xdot, self.ydot = x, y, xd, yd

        if self.reward_type == "paper":
            if terminated:
                reward = 1.0
            elif ax == 0.0 and ay == 0.0:
                reward = -1.0 / 10000.0
            else:
                reward = -5.0 / 10000.0
        else:
            reward = 10.0 if terminated else 0.0
        return self._obs(), reward, terminated, False, {"is_success": terminated}

    def render(self):
        """An RGB image (``RENDER_SIZE``², y up): obstacles, the goal circle and the ball."""
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        size = RENDER_SIZE
        image = np.empty((size, size, 3), dtype=np.uint8)
        image[:] = _COLOURS["free"]
        image[_obstacle_image_mask(self.config.polygons, size)] = _COLOURS["obstacle"]
        centres = (np.arange(size) + 0.5) / size
        px, py = centres[None, :], centres[::-1, None]
        for (cx, cy), rad, colour in (
            (self.goal, self.goal_radius, _COLOURS["goal"]),
            ((self.x, self.y), self.radius, _COLOURS["ball"]),
        ):
            image[(px - cx) ** 2 + (py - cy) ** 2 < rad * rad] = colour
        return image

    def close(self):
        """Nothing to release (no window)."""
