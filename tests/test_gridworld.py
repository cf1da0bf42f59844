"""ptf/GridWorld-v0 (Sec. 5.1): moves, walls, observations, reward, truncation, seeding, errors."""
import numpy as np
import pytest
import gymnasium as gym
from gymnasium.utils.env_checker import check_env
from scipy.stats import chisquare

import envs  # noqa: F401  (registers ptf/GridWorld-v0)
from envs.gridworld import GridWorldEnv, free_cells, load_layout

UP_Y, LEFT_X, DOWN_Y, RIGHT_X = 0, 1, 2, 3  # 0: y−1, 1: x−1, 2: y+1, 3: x+1


def expected_obs(x, y, flags):
    """A 53-d vector written from its parts: one-hot x, one-hot y (offset 24), the 8 flags."""
    obs = np.zeros(53, np.float32)
    obs[x] = 1
    obs[24 + y] = 1
    obs[45:] = flags
    return obs


@pytest.mark.parametrize(
    "action, cell", [(UP_Y, (2, 13)), (LEFT_X, (1, 14)), (DOWN_Y, (2, 15)), (RIGHT_X, (3, 14))]
)
def test_each_action_moves_one_cell(action, cell):
    env = GridWorldEnv(start=(2, 14))  # (2, 14) has four free neighbours on W
    env.reset(seed=0)
    obs, reward, term, trunc, info = env.step(action)
    assert env.agent == cell
    assert np.flatnonzero(obs[:45]).tolist() == [cell[0], 24 + cell[1]]
    assert (reward, term, trunc, info["is_success"]) == (0.0, False, False, False)


def test_walls_block_moves():
    env = GridWorldEnv(start=(3, 14))  # (4, 14) is a wall of the top-left room
    env.reset(seed=0)
    env.step(RIGHT_X)
    assert env.agent == (3, 14)
    env = GridWorldEnv(start=(1, 1))  # bottom-left corner: walls left and below
    env.reset(seed=0)
    env.step(UP_Y)
    env.step(LEFT_X)
    assert env.agent == (1, 1)
    env.step(RIGHT_X)
    env.step(DOWN_Y)
    assert env.agent == (2, 2)


@pytest.mark.parametrize(
    "cell, flags",
    [
        # flags at (0,+1) (0,−1) (+1,0) (−1,0) (+1,+1) (−1,−1) (+1,−1) (−1,+1), read off map W
        ((1, 1), [0, 1, 0, 1, 0, 1, 1, 1]),
        ((15, 9), [1, 0, 1, 0, 1, 0, 0, 1]),
        ((5, 16), [0, 0, 1, 1, 1, 1, 0, 0]),  # the door between the two left rooms
        ((22, 19), [1, 0, 1, 0, 1, 0, 1, 1]),
    ],
)
def test_observation_all_53_entries(cell, flags):
    goal = (3, 18) if cell != (3, 18) else (15, 9)
    env = GridWorldEnv(goal=goal, start=cell)
    obs, info = env.reset(seed=0)
    assert obs.shape == (53,) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs, expected_obs(*cell, flags))
    assert info == {"is_success": False}


def test_returned_observation_cannot_corrupt_cache():
    env = GridWorldEnv(start=(1, 1))
    obs, _ = env.reset(seed=0)
    obs[:] = 7.0
    obs2, *_ = env.step(LEFT_X)  # blocked: same cell again
    np.testing.assert_array_equal(obs2, expected_obs(1, 1, [0, 1, 0, 1, 0, 1, 1, 1]))
    assert obs2.flags.writeable


@pytest.mark.parametrize("start, action", [((14, 9), RIGHT_X), ((15, 8), DOWN_Y)])
def test_goal_reward_and_termination(start, action):
    env = gym.make("ptf/GridWorld-v0", goal=(15, 9), start=start)
    env.reset(seed=0)
    obs, reward, term, trunc, info = env.step(action)
    assert (reward, term, trunc, info["is_success"]) == (5.0, True, False, True)
    assert obs[15] == 1 and obs[24 + 9] == 1


def test_goal_reward_is_configurable_and_zero_elsewhere():
    env = GridWorldEnv(goal=(15, 9), start=(13, 9), goal_reward=1.5)
    env.reset(seed=0)
    assert env.step(RIGHT_X)[1:4] == (0.0, False, False)
    assert env.step(RIGHT_X)[1:3] == (1.5, True)


def test_truncation_at_step_100():
    env = gym.make("ptf/GridWorld-v0", start=(1, 1))
    env.reset(seed=0)
    for t in range(1, 101):
        _, reward, term, trunc, info = env.step(LEFT_X)  # bumps the wall every step
        assert (reward, term, info["is_success"]) == (0.0, False, False)
        assert trunc == (t == 100)


def test_random_starts_uniform_never_goal_or_wall():
    env = GridWorldEnv(goal=(15, 9))
    walls = load_layout("W")
    env.reset(seed=123)
    counts = {}
    for _ in range(6000):
        env.reset()
        counts[env.agent] = counts.get(env.agent, 0) + 1
    assert (15, 9) not in counts
    assert not any(walls[c] for c in counts)
    assert len(counts) == 300  # every free cell but the goal
    assert chisquare(list(counts.values())).pvalue > 0.01


def test_same_seed_same_trajectory():
    actions = np.random.default_rng(5).integers(0, 4, 200).tolist()

    def run(seed):
        env = gym.make("ptf/GridWorld-v0")
        obs, _ = env.reset(seed=seed)
        cells = [env.unwrapped.agent]
        for a in actions:
            obs, r, term, trunc, _ = env.step(a)
            cells.append(env.unwrapped.agent)
            if term or trunc:
                env.reset()
                cells.append(env.unwrapped.agent)
        return cells

    assert run(11) == run(11)
    assert len({run(s)[0] for s in range(8)}) >= 6  # seeds do change the start


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"goal": (0, 0)}, "goal"),
        ({"goal": (4, 14)}, "goal"),
        ({"goal": (30, 5)}, "goal"),
        ({"goal": (1.5, 2)}, "goal"),
        ({"start": (4, 14)}, "start"),
        ({"start": (-1, 3)}, "start"),
        ({"start": (15, 9), "goal": (15, 9)}, "start"),
        ({"layout": "X"}, "layout"),
        ({"render_mode": "human"}, "render_mode"),
        ({"goal_reward": float("nan")}, "goal_reward"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, word):
    with pytest.raises(ValueError, match=word):
        GridWorldEnv(**kwargs)


def test_bad_action_raises_value_error():
    env = GridWorldEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(4)


def test_render_image():
    env = GridWorldEnv(goal=(15, 9), start=(1, 1), render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (21 * 20, 24 * 20, 3) and img.dtype == np.uint8

    def pixel(x, y):  # centre of cell (x, y); y = 0 is the bottom row of the image
        return tuple(img[(20 - y) * 20 + 10, x * 20 + 10])

    assert pixel(1, 1) == (210, 40, 40)  # agent red
    assert pixel(15, 9) == (40, 170, 60)  # goal green
    assert pixel(0, 0) == (40, 40, 40)  # wall dark
    assert pixel(2, 14) == (235, 235, 235)  # free light
    assert GridWorldEnv().render() is None


def test_free_cell_counts():
    assert len(free_cells("W")) == 301
    assert len(free_cells("W_prime")) == 305
    assert GridWorldEnv.layout_free_cells("W_prime") == GridWorldEnv(layout="W_prime").free_cells
    assert int(load_layout("W").sum()) == 203


def test_custom_layout_file(tmp_path):
    rows = ["." * 24 for _ in range(21)]
    rows[20 - 3] = "." * 5 + "1" + "." * 18  # a single wall at (5, 3)
    path = tmp_path / "open.txt"
    path.write_text("\n".join(rows) + "\n")
    env = GridWorldEnv(layout=str(path), goal=(23, 20), start=(0, 0))
    assert len(env.free_cells) == 503
    obs, _ = env.reset(seed=0)
    # Off the grid counts as a wall: below and to the left of (0, 0).
    np.testing.assert_array_equal(obs, expected_obs(0, 0, [0, 1, 0, 1, 0, 1, 1, 1]))
    env.step(UP_Y)
    assert env.agent == (0, 0)
    env = GridWorldEnv(layout=path, goal=(23, 20), start=(4, 3))
    env.reset(seed=0)
    env.step(RIGHT_X)
    assert env.agent == (4, 3)
    with pytest.raises(ValueError, match="goal"):
        GridWorldEnv(layout=path, goal=(5, 3))
    bad = tmp_path / "bad.txt"
    bad.write_text("\n".join(rows[:20]))
    with pytest.raises(ValueError, match="21 lines"):
        GridWorldEnv(layout=bad)


def test_check_env_passes():
    check_env(gym.make("ptf/GridWorld-v0").unwrapped, skip_render_check=True)
    check_env(gym.make("ptf/GridWorld-v0", render_mode="rgb_array").unwrapped,
              skip_render_check=False)
