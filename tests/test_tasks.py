"""The named-task table (envs/tasks.py): every task builds, passes check_env, and has its goal."""
import math
import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

from envs.tasks import DEFAULT_TARGET, SOURCE_TASKS, TASKS, get_task, make_task


@pytest.mark.parametrize("name", list(TASKS))
def test_every_named_task_passes_check_env(name):
    env = make_task(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite reacher bounds and the wrapped-env notice
        check_env(env.unwrapped, skip_render_check=True)
    env.close()


def test_the_table_is_the_spec_table():
    assert len(TASKS) == 17
    assert SOURCE_TASKS == {"grid": ["grid-G1", "grid-G2", "grid-G3", "grid-G4"],
                            "pinball": ["pinball-G1", "pinball-G2", "pinball-G3"],
                            "reacher": ["reacher-R1", "reacher-R2", "reacher-R3", "reacher-R4"]}
    assert [get_task(f"grid-G{i}").kwargs["goal"] for i in range(1, 5)] == \
        [(3, 18), (21, 18), (3, 2), (14, 1)]
    assert get_task("grid-g").kwargs["goal"] == (5, 17)
    assert get_task("grid-Wprime-gprime").kwargs == {"layout": "W_prime", "goal": (15, 9)}
    assert get_task("pinball-gprime").kwargs == {"goal": (0.1, 0.1), "start": None}
    assert get_task("pinball-G2").kwargs == {"goal": (0.9, 0.9), "start": (0.6, 0.4)}
    r1, t = get_task("reacher-R1").kwargs, get_task("reacher-T").kwargs
    assert (r1["target_angle"], r1["target_size"]) == (0.75 * math.pi, 0.025)
    assert (t["target_angle"], t["target_radius"], t["target_size"]) == (0.75 * math.pi, 0.15, 0.015)
    assert DEFAULT_TARGET == {"grid": "grid-gprime", "pinball": "pinball-gprime",
                              "reacher": "reacher-T"}


def test_time_limits_and_overrides():
    assert make_task("grid-g").spec.max_episode_steps == 100
    assert make_task("pinball-g").spec.max_episode_steps == 500
    assert make_task("reacher-T").spec.max_episode_steps == 1000
    assert make_task("grid-g", goal=(7, 3)).unwrapped.goal == (7, 3)


def test_unknown_task_names_the_allowed_ones():
    with pytest.raises(ValueError, match="unknown task 'grid-x'; allowed: grid-G1"):
        get_task("grid-x")
    with pytest.raises(gym.error.Error):
        gym.make("ptf/Nope-v0")
