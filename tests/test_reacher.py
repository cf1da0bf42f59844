"""ptf/Reacher-v0 (Sec. 5.3): target placement, reward and end, seeding, dm_control equivalence."""
import math
import warnings

import envs  # noqa: F401  (first: registers ptf/Reacher-v0 and sets MUJOCO_GL before dm_control loads)
import gymnasium as gym
import numpy as np
import pytest
from dm_control.rl import control
from dm_control.suite import reacher as dm_reacher
from dm_control.utils import rewards
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

from envs.reacher import DENSE_EPISODE_STEPS, PlacedTargetReacher, ReacherEnv

LINK = 0.12  # both links of dm_control's reacher.xml: hand at 0.12 from the shoulder, finger 0.12 further


def ik(x, y):
    """Joint angles (shoulder, wrist) putting the finger centre at (x, y); elbow-positive branch."""
    cos_wrist = (x * x + y * y - 2 * LINK**2) / (2 * LINK**2)
    wrist = math.acos(cos_wrist)
    shoulder = math.atan2(y, x) - math.atan2(LINK * math.sin(wrist), LINK + LINK * math.cos(wrist))
    return shoulder, wrist


def put_finger_at(env, x, y):
    physics = env.physics
    physics.named.data.qpos[:] = ik(x, y)
    physics.named.data.qvel[:] = 0.0
    physics.forward()


def target_xy(angle, radius):
    return radius * math.sin(angle), radius * math.cos(angle)


@pytest.mark.parametrize(
    "angle, radius, size",
    [(0.75 * math.pi, 0.15, 0.015), (0.25 * math.pi, 0.1, 0.06), (1.75 * math.pi, 0.2, 0.035)],
)
def test_target_is_where_asked(angle, radius, size):
    env = ReacherEnv(target_angle=angle, target_radius=radius, target_size=size)
    env.reset(seed=1)
    named = env.physics.named
    x, y = target_xy(angle, radius)
    np.testing.assert_allclose(named.data.geom_xpos["target"], [x, y, 0.01], atol=1e-12)
    assert named.model.geom_size["target", 0] == pytest.approx(size, abs=1e-15)
    assert env.reach_distance == pytest.approx(size + 0.01, abs=1e-15)


def test_observation_is_position_to_target_velocity():
    env = ReacherEnv()
    env.reset(seed=2)
    obs, *_ = env.step(np.array([0.7, -0.4], np.float32))
    named = env.physics.named.data
    expected = np.concatenate([
        named.qpos[:], named.geom_xpos["target", :2] - named.geom_xpos["finger", :2], named.qvel[:],
    ]).astype(np.float32)
    assert obs.dtype == np.float32 and obs.shape == (6,)
    np.testing.assert_array_equal(obs, expected)
    assert abs(obs[4]) > 1e-3  # the action did move the arm


def test_action_is_clipped():
    env = ReacherEnv()
    env.reset(seed=0)
    env.step(np.array([5.0, -3.0], np.float32))
    np.testing.assert_array_equal(env.physics.data.ctrl, [1.0, -1.0])


def test_inverse_kinematics_helper_reaches_the_point():
    env = ReacherEnv()
    env.reset(seed=0)
    x, y = target_xy(0.75 * math.pi, 0.15)
    put_finger_at(env, x, y)
    assert env.finger_to_target_dist() < 1e-12


@pytest.mark.parametrize("size", [0.015, 0.06])
def test_reward_and_termination_at_the_target_surface(size):
    env = ReacherEnv(target_size=size)
    env.reset(seed=0)
    x, y = target_xy(0.75 * math.pi, 0.15)
    direction = np.array([0.6, 0.8])  # any unit vector
    zero = np.zeros(2, np.float32)

    inside = (x, y) + (size + 0.01 - 1e-4) * direction
    put_finger_at(env, *inside)
    _, reward, terminated, truncated, info = env.step(zero)
    assert (reward, terminated, truncated, info["is_success"]) == (1.0, True, False, True)
    assert env.finger_to_target_dist() == pytest.approx(size + 0.01 - 1e-4, abs=1e-9)

    outside = (x, y) + (size + 0.01 + 1e-3) * direction
    put_finger_at(env, *outside)
    _, reward, terminated, truncated, info = env.step(zero)
    assert (reward, terminated, truncated, info["is_success"]) == (0.0, False, False, False)


def test_dense_steps_rewards_each_step_and_caps_at_250():
    env = ReacherEnv(reward="dense_steps")
    env.reset(seed=0)
    x, y = target_xy(0.75 * math.pi, 0.15)
    put_finger_at(env, x + 0.02, y)  # inside size + finger = 0.025
    zero = np.zeros(2, np.float32)
    for t in range(1, DENSE_EPISODE_STEPS + 1):
        _, reward, terminated, truncated, info = env.step(zero)
        assert reward == rewards.tolerance(env.finger_to_target_dist(), (0, 0.025)) == 1.0
        assert not terminated and info["is_success"]
        assert truncated == (t == 250)


def test_truncation_at_1000_through_gym_make():
    env = gym.make("ptf/Reacher-v0")
    env.reset(seed=3)
    zero = np.zeros(2, np.float32)  # a still arm (zero velocity at reset) never reaches the target
    ends = []
    for t in range(1, 1001):
        _, reward, terminated, truncated, _ = env.step(zero)
        assert reward == 0.0 and not terminated
        if truncated:
            ends.append(t)
    assert ends == [1000]


def rollout(seed, steps=60):
    env = gym.make("ptf/Reacher-v0")
    obs, _ = env.reset(seed=seed)
    actions = np.random.default_rng(7).uniform(-1, 1, (steps, 2)).astype(np.float32)
    trajectory = [obs]
    for a in actions:
        trajectory.append(env.step(a)[0])
    return np.array(trajectory)


def test_same_seed_same_trajectory_different_seed_differs():
    a, b, c = rollout(11), rollout(11), rollout(12)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a[0, :2] - c[0, :2]).max() > 1e-3
    assert np.abs(a - c).max() > 0.1


def test_matches_dm_control_environment_step_for_step():
    """Stepping the physics directly gives what dm_control's control.Environment gives."""
    seed, angle, radius, size = 5, 1.25 * math.pi, 0.15, 0.04
    env = ReacherEnv(target_angle=angle, target_radius=radius, target_size=size, reward="dense_steps")
    obs, _ = env.reset(seed=seed)
    # The env seeds its task's RandomState with the first draw of its np_random.
    task_seed = int(seeding.np_random(seed)[0].integers(2**32))
    physics = dm_reacher.Physics.from_xml_string(*dm_reacher.get_model_and_assets())
    task = PlacedTargetReacher(angle, radius, size, random=np.random.RandomState(task_seed))
    dm_env = control.Environment(physics, task, flat_observation=True)
    dm_obs = dm_env.reset().observation["observations"]
    np.testing.assert_array_equal(obs, dm_obs.astype(np.float32))

    actions = np.random.default_rng(0).uniform(-1, 1, (200, 2)).astype(np.float32)
    for a in actions:
        obs, reward, *_ = env.step(a)
        ts = dm_env.step(a)
        np.testing.assert_array_equal(obs, ts.observation["observations"].astype(np.float32))
        assert reward == ts.reward
    assert abs(obs[0]) > 0.05  # the arm did travel


def test_reset_never_starts_on_the_target():
    # A big target at the centre: dm_control's joint draw lands the finger inside ~64 % of the time.
    env = ReacherEnv(target_radius=0.0, target_size=0.2)
    raw = np.random.RandomState(0)
    inside = 0
    for k in range(200):
        env.physics.named.data.qpos[:] = [raw.uniform(-np.pi, np.pi), raw.uniform(*np.radians([-160, 160]))]
        env.physics.forward()
        inside += env.finger_to_target_dist() <= env.reach_distance
    assert 100 < inside < 160
    for seed in range(30):
        obs, _ = env.reset(seed=seed)
        assert np.hypot(obs[2], obs[3]) > 0.21


@pytest.mark.parametrize(
    "kwargs, name",
    [
        ({"target_size": 0.0}, "target_size"),
        ({"target_size": -0.01}, "target_size"),
        ({"target_radius": 0.25}, "target_radius"),
        ({"target_radius": -0.1}, "target_radius"),
        ({"target_angle": float("nan")}, "target_angle"),
        ({"reward": "dense"}, "reward"),
        ({"render_mode": "human"}, "render_mode"),
    ],
)
def test_bad_arguments_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ReacherEnv(**kwargs)


def test_check_env_passes():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the infinite observation bounds draw a warning
        check_env(gym.make("ptf/Reacher-v0").unwrapped)


def test_render_rgb_array():
    env = gym.make("ptf/Reacher-v0", render_mode="rgb_array")
    env.reset(seed=0)
    image = env.render()
    env.close()
    assert image.shape == (240, 240, 3) and image.dtype == np.uint8
    assert image.std() > 10  # arena, arm and target, not a blank frame
