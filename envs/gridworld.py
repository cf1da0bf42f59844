"""The four-room grid world ``ptf/GridWorld-v0`` (maps W and W′ of the PTF paper, Sec. 5.1).

Every per-cell quantity (observation, the four successors) is computed once in ``__init__``, so
``step`` is a few lookups: the env is stepped millions of times by the A3C workers.
"""
from __future__ import annotations

import numbers
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
from gymnasium import spaces

WIDTH, HEIGHT = 24, 21  # columns (x) and rows (y) of every map (Sec. 5.1)
DATA_DIR = Path(__file__).parent / "data"
LAYOUTS = {"W": DATA_DIR / "W.txt", "W_prime": DATA_DIR / "W_prime.txt"}

#: Action -> (dx, dy), in the order the authors' policies were trained on: 0: y−1, 1: x−1,
#: 2: y+1, 3: x+1.
ACTIONS = ((0, -1), (-1, 0), (0, 1), (1, 0))
#: Neighbour offsets of the 8 wall flags, in the order the authors' policies were trained on.
NEIGHBOURS = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (-1, -1), (1, -1), (-1, 1))
OBS_SIZE = WIDTH + HEIGHT + len(NEIGHBOURS)  # 53

CELL_PX = 20  # render: pixels per cell
_COLOURS = {
    "wall": (40, 40, 40),
    "free": (235, 235, 235),
    "goal": (40, 170, 60),
    "agent": (210, 40, 40),
}


def load_layout(layout: str | os.PathLike = "W") -> np.ndarray:
    """The wall mask of a map (``1`` wall) as a bool array indexed ``[x, y]``, y = 0 at the bottom."""
    if isinstance(layout, str) and layout in LAYOUTS:
        path = LAYOUTS[layout]
    elif isinstance(layout, (str, os.PathLike)) and Path(layout).is_file():
        path = Path(layout)
    else:
        raise ValueError(
            f"layout must be one of {sorted(LAYOUTS)} or the path of a map file; got {layout!r}"
        )
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise ValueError(f"layout file {str(path)!r} cannot be read: {err}") from None
    rows = [line.rstrip() for line in text.splitlines()]
    while rows and not rows[-1]:
        rows.pop()  # trailing blank lines are harmless
    if len(rows) != HEIGHT or any(len(r) != WIDTH or set(r) - {"1", "."} for r in rows):
        raise ValueError(
            f"layout file {str(path)!r} must hold {HEIGHT} lines of {WIDTH} characters "
            "'1' (wall) or '.' (free)"
        )
    # The file's first line is the top row (y = HEIGHT-1); flip so that walls[x, 0] is the bottom.
    grid = np.array([[c == "1" for c in r] for r in rows], dtype=bool)
    return np.ascontiguousarray(grid[::-1].T)


def free_cells(layout: str | os.PathLike = "W") -> list[tuple[int, int]]:
    """All free cells ``(x, y)`` of a map, sorted by x then y."""
    walls = load_layout(layout)
    return [(x, y) for x in range(WIDTH) for y in range(HEIGHT) if not walls[x, y]]


def _is_wall(walls: np.ndarray, x: int, y: int) -> bool:
    # Off the grid counts as wall, both for moves and for the observation flags.
    return not (0 <= x < WIDTH and 0 <= y < HEIGHT) or bool(walls[x, y])


def observation_of(walls: np.ndarray, x: int, y: int) -> np.ndarray:
    """The 53-d observation of cell (x, y): one-hot x ++ one-hot y ++ 8 wall flags (paper appendix)."""
    obs = np.zeros(OBS_SIZE, dtype=np.float32)
    obs[x] = 1.0
    obs[WIDTH + y] = 1.0
    for i, (dx, dy) in enumerate(NEIGHBOURS):
        obs[WIDTH + HEIGHT + i] = float(_is_wall(walls, x + dx, y + dy))
    return obs


def _cell(value, name: str, walls: np.ndarray) -> tuple[int, int]:
    """Validate a cell argument: two integers, inside the grid, not a wall."""
    try:
        x, y = value
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a pair (x, y) of integers; got {value!r}") from None
    if not all(isinstance(v, numbers.Integral) and not isinstance(v, bool) for v in (x, y)):
        raise ValueError(f"{name} must be a pair (x, y) of integers; got {value!r}")
    x, y = int(x), int(y)
    if not (0 <= x < WIDTH and 0 <= y < HEIGHT):
        raise ValueError(
            f"{name} {(x, y)} is outside the grid; allowed 0 <= x < {WIDTH}, 0 <= y < {HEIGHT}"
        )
    if walls[x, y]:
        raise ValueError(f"{name} {(x, y)} is a wall; allowed: a free cell of the layout")
    return x, y


class GridWorldEnv(gym.Env):
    """``ptf/GridWorld-v0`` (Sec. 5.1): reach ``goal`` on map W or W′; +5 on entry, else 0."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, layout="W", goal=(15, 9), start=None, goal_reward=5.0, render_mode=None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array'; got {render_mode!r}")
        if not isinstance(goal_reward, numbers.Real) or not np.isfinite(goal_reward):
            raise ValueError(f"goal_reward must be a finite number; got {goal_reward!r}")
        self.render_mode = render_mode
        self.layout = layout
        self.walls = load_layout(layout)
        self.goal = _cell(goal, "goal", self.walls)
        self.start = None if start is None else _cell(start, "start", self.walls)
        if self.start == self.goal:
            raise ValueError(f"start {self.start} equals goal; allowed: any other free cell")
        self.goal_reward = float(goal_reward)

        self.free_cells = free_cells(layout)
        index = {c: i for i, c in enumerate(self.free_cells)}
        self._goal_index = index[self.goal]
        self._start_indices = [i for i, c in enumerate(self.free_cells) if c != self.goal]

        obs = np.stack([observation_of(self.walls, x, y) for x, y in self.free_cells])
        obs.flags.writeable = False  # the cache: step hands out copies of its rows
        self._obs = obs
        self._obs_rows = list(obs)
        # _moves[i][a] = successor cell index; a dict so that a bad action is detected cheaply.
        self._moves = []
        for x, y in self.free_cells:
            succ = {}
            for a, (dx, dy) in enumerate(ACTIONS):
                nx, ny = x + dx, y + dy
                succ[a] = index[(x, y)] if _is_wall(self.walls, nx, ny) else index[(nx, ny)]
            self._moves.append(succ)

        self.observation_space = spaces.Box(0.0, 1.0, (OBS_SIZE,), dtype=np.float32)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self._s = None  # index into free_cells of the agent; None before the first reset

    @staticmethod
    def layout_free_cells(layout="W") -> list[tuple[int, int]]:
        """All free cells ``(x, y)`` of ``layout`` (for evaluation over every start)."""
        return free_cells(layout)

    @property
    def agent(self) -> tuple[int, int] | None:
        """The agent's cell ``(x, y)``; None before the first reset."""
        return None if self._s is None else self.free_cells[self._s]

    def reset(self, *, seed=None, options=None):
        """Start at ``start`` or, if None, uniformly at a free cell other than the goal."""
        super().reset(seed=seed)
        if self.start is not None:
            self._s = self.free_cells.index(self.start)
        else:
            self._s = self._start_indices[int(self.np_random.integers(len(self._start_indices)))]
        return self._obs_rows[self._s].copy(), {"is_success": False}

    def step(self, action):
        """Move one cell (walls block); ``goal_reward`` and terminated on entering the goal."""
        if self._s is None:
            raise RuntimeError("call reset() before step()")
        try:
            s = self._moves[self._s].get(action)
        except TypeError:  # e.g. a 0-d numpy array, which is unhashable
            s = self._moves[self._s].get(int(action)) if np.ndim(action) == 0 else None
        if s is None:
            raise ValueError(f"action must be an integer in 0..3; got {action!r}")
        self._s = s
        if s == self._goal_index:
            return self._obs_rows[s].copy(), self.goal_reward, True, False, {"is_success": True}
        return self._obs_rows[s].copy(), 0.0, False, False, {"is_success": False}

    def render(self):
        """An RGB uint8 image, ``CELL_PX`` pixels per cell, y = 0 at the bottom (numpy only)."""
        if self.render_mode is None:
            return None
        colour = np.empty((WIDTH, HEIGHT, 3), dtype=np.uint8)
        colour[:] = _COLOURS["free"]
        colour[self.walls] = _COLOURS["wall"]
        colour[self.goal] = _COLOURS["goal"]
        if self._s is not None:
            colour[self.agent] = _COLOURS["agent"]
        # [x, y] -> image rows top-down (y = HEIGHT-1 first), columns = x.
        image = colour.transpose(1, 0, 2)[::-1]
        return np.repeat(np.repeat(image, CELL_PX, axis=0), CELL_PX, axis=1)
