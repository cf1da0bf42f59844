"""Tests of ``ptf/Pinball-v0`` (Sec. 5.2, with the authors' collision rules).

States are built directly through the unwrapped env's ``set_state(x, y, xdot, ydot)`` (it sets
the attributes ``x``, ``y``, ``xdot``, ``ydot``). With r = 0.02 a sub-step moves the ball by
0.001 · v, so the numbers below follow by hand from the env's rules.
"""
import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs  # noqa: F401  (registers ptf/Pinball-v0)
from envs.pinball import PinballEnv, ball_overlaps, load_config

ZERO = np.zeros(2, dtype=np.float32)
R = 0.02


def _env(tmp_path, polygons, goal=(0.9, 0.9), start=(0.5, 0.5), **kwargs):
    """An env on a small test map of the given polygons (each a flat list of coordinates)."""
    cfg = tmp_path / "test.cfg"
    lines = ["ball 0.02", "target 0.9 0.9 0.04", "start 0.5 0.5"]
    lines += ["polygon " + " ".join(str(v) for v in p) for p in polygons]
    cfg.write_text("\n".join(lines) + "\n")
    env = PinballEnv(config=str(cfg), goal=goal, start=start, **kwargs)
    env.reset(seed=0)
    return env


FLOOR = [0, 0, 1, 0, 1, 0.1, 0, 0.1]  # the slab y ≤ 0.1
RIGHT_WALL = [0.9, 0, 1, 0, 1, 1, 0.9, 1]  # the slab x ≥ 0.9
LEFT_WALL = [0, 0, 0.1, 0, 0.1, 1, 0, 1]  # the slab x ≤ 0.1
SQUARE = [0.4, 0.4, 0.6, 0.4, 0.6, 0.6, 0.4, 0.6]


def test_reflection_off_horizontal_wall(tmp_path):
    env = _env(tmp_path, [FLOOR])
    env.set_state(0.5, 0.1 + R + 0.0005, 0.5, -1.0)  # touches the floor after sub-step 0
    obs, *_ = env.step(ZERO)
    assert env.xdot == pytest.approx(0.5 * 0.995, abs=1e-12)
    assert env.ydot == pytest.approx(1.0 * 0.995, abs=1e-12)
    assert env.y == pytest.approx(0.1205 - 0.001 + 19 * 0.001, abs=1e-12)
    assert env.x == pytest.approx(0.5 + 20 * 0.0005, abs=1e-12)
    assert obs[3] == pytest.approx(0.995, abs=1e-6)


def test_ball_moving_away_from_a_touched_wall_is_not_reflected(tmp_path):
    # Within r of the floor but moving up: the angle to the closest point is π > π/1.99.
    env = _env(tmp_path, [FLOOR])
    env.set_state(0.5, 0.1 + 0.015, 0.3, 0.5)
    env.step(ZERO)
    assert (env.xdot, env.ydot) == pytest.approx((0.3 * 0.995, 0.5 * 0.995), abs=1e-12)
    assert env.y == pytest.approx(0.125, abs=1e-12)


def test_reflection_off_vertical_wall(tmp_path):
    env = _env(tmp_path, [RIGHT_WALL], goal=(0.5, 0.9))
    env.set_state(0.9 - R - 0.0005, 0.5, 1.0, 0.3)
    env.step(ZERO)
    assert env.xdot == pytest.approx(-0.995, abs=1e-12)
    assert env.ydot == pytest.approx(0.3 * 0.995, abs=1e-12)
    assert env.x == pytest.approx(0.8795 + 0.001 - 19 * 0.001, abs=1e-12)


def test_reflection_off_slanted_edge_uses_its_normal(tmp_path):
    # Hypotenuse y = x − 0.2 (normal (−1, 1)/√2): a ball moving +x leaves moving +y.
    env = _env(tmp_path, [[0.5, 0.3, 0.9, 0.7, 0.9, 0.3]], start=(0.3, 0.5))
    x0 = 0.7 - 0.0288
    env.set_state(x0, 0.5, 1.0, 0.0)
    env.step(ZERO)
    assert env.xdot == pytest.approx(0.0, abs=1e-12)
    assert env.ydot == pytest.approx(0.995, abs=1e-12)
    assert env.x == pytest.approx(x0 + 0.001, abs=1e-12)
    assert env.y == pytest.approx(0.5 + 19 * 0.001, abs=1e-12)


def test_corner_hit_reverses_velocity(tmp_path):
    # Ball heading diagonally into the square's corner (0.4, 0.4): both edges hit at sub-step 0.
    env = _env(tmp_path, [SQUARE], start=(0.2, 0.2))
    env.set_state(0.4 - 0.0145, 0.4 - 0.0145, 1.0, 1.0)
    env.step(ZERO)
    assert (env.xdot, env.ydot) == pytest.approx((-0.995, -0.995), abs=1e-12)
    assert env.x == pytest.approx(0.3855 + 0.001 - 19 * 0.001, abs=1e-12)


def test_two_polygons_hit_reverse_velocity(tmp_path):
    # Floor and left wall are separate polygons meeting at (0.1, 0.1); each is hit by one edge,
    # which would reflect one component only, but two polygons at once reverse the velocity.
    env = _env(tmp_path, [FLOOR, LEFT_WALL])
    env.set_state(0.1 + R + 0.0005, 0.1 + R + 0.0005, -1.0, -1.0)
    env.step(ZERO)
    assert (env.xdot, env.ydot) == pytest.approx((0.995, 0.995), abs=1e-12)


def test_extra_substep_after_a_hit_at_substep_19(tmp_path):
    # vy = −1: the ball first touches the floor after the 20th move (sub-step 19). The rule then
    # moves it once more with the reflected velocity: y = 0.1195 + 0.001 instead of 0.1195.
    env = _env(tmp_path, [FLOOR])
    env.set_state(0.5, 0.1395, 0.0, -1.0)
    env.step(ZERO)
    assert env.ydot == pytest.approx(0.995, abs=1e-12)
    assert env.y == pytest.approx(0.1205, abs=1e-12)
    # Two polygons hit at sub-step 19 reverse the velocity but get no extra move.
    env = _env(tmp_path, [FLOOR, LEFT_WALL])
    env.set_state(0.1395, 0.1395, -1.0, -1.0)
    env.step(ZERO)
    assert (env.xdot, env.ydot) == pytest.approx((0.995, 0.995), abs=1e-12)
    assert (env.x, env.y) == pytest.approx((0.1195, 0.1195), abs=1e-12)


def test_drag_and_free_flight(tmp_path):
    env = _env(tmp_path, [FLOOR])
    env.set_state(0.3, 0.5, 1.0, -0.5)
    env.step(ZERO)
    assert (env.xdot, env.ydot) == pytest.approx((0.995, -0.4975), abs=1e-12)
    assert (env.x, env.y) == pytest.approx((0.32, 0.49), abs=1e-12)  # moved v · r in 20 sub-steps


def test_velocity_and_action_clip(tmp_path):
    env = _env(tmp_path, [FLOOR])
    env.set_state(0.3, 0.5, 1.9, -1.95)
    env.step(np.array([1.0, -1.0], dtype=np.float32))
    assert (env.xdot, env.ydot) == pytest.approx((2.0 * 0.995, -2.0 * 0.995), abs=1e-12)
    env.set_state(0.3, 0.5, 0.0, 0.0)
    env.step(np.array([5.0, -3.0], dtype=np.float32))  # clipped to (1, −1): v += a / 5
    assert (env.xdot, env.ydot) == pytest.approx((0.2 * 0.995, -0.2 * 0.995), abs=1e-12)


def test_goal_ends_the_step_inside_the_substeps(tmp_path):
    env = _env(tmp_path, [FLOOR], goal=(0.5, 0.5), start=(0.3, 0.3))
    env.set_state(0.5 - 0.0445, 0.5, 1.0, 0.0)  # inside the goal after the 5th move
    obs, reward, terminated, truncated, info = env.step(ZERO)
    assert terminated and not truncated and info["is_success"]
    assert reward == 1.0
    assert env.x == pytest.approx(0.4605, abs=1e-12)  # not 0.4755, where 20 moves would end
    assert env.xdot == 1.0  # the step ended before the drag
    assert obs[0] == pytest.approx(0.4605, abs=1e-6)


def test_paper_and_sparse_rewards(tmp_path):
    env = _env(tmp_path, [FLOOR])
    env.set_state(0.3, 0.5)
    _, r_thrust, _, _, info = env.step(np.array([0.3, 0.0], dtype=np.float32))
    assert r_thrust == -5e-4 and info["is_success"] is False
    _, r_null, *_ = env.step(ZERO)
    assert r_null == -1e-4
    sparse = _env(tmp_path, [FLOOR], goal=(0.5, 0.5), start=(0.3, 0.3), reward="sparse")
    sparse.set_state(0.3, 0.3)
    assert sparse.step(np.array([1.0, 1.0], dtype=np.float32))[1] == 0.0
    sparse.set_state(0.5 - 0.0445, 0.5, 1.0, 0.0)
    assert sparse.step(ZERO)[1] == 10.0


def test_truncation_at_step_500_through_gym_make():
    env = gym.make("ptf/Pinball-v0", goal=(0.1, 0.1), start=(0.6, 0.4))
    env.reset(seed=0)
    for t in range(1, 501):
        obs, reward, terminated, truncated, info = env.step(ZERO)  # the ball never moves
        assert not terminated
        if truncated:
            break
    assert t == 500 and truncated and reward == -1e-4
    assert obs.tolist() == pytest.approx([0.6, 0.4, 0.0, 0.0], abs=1e-7)


def _edge_distances(xs, ys, polygons):
    """Least distance from each point to any polygon edge (independent of the env's code)."""
    best = np.full(len(xs), np.inf)
    for poly in polygons:
        for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1]):
            dx, dy = x2 - x1, y2 - y1
            t = np.clip(((xs - x1) * dx + (ys - y1) * dy) / (dx * dx + dy * dy), 0.0, 1.0)
            best = np.minimum(best, np.hypot(x1 + t * dx - xs, y1 + t * dy - ys))
    return best


def _winding_number(x, y, poly):
    """Winding number by summed angles: a different algorithm from the env's even–odd test."""
    total = 0.0
    for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1]):
        a = math.atan2(y1 - y, x1 - x)
        b = math.atan2(y2 - y, x2 - x)
        total += (b - a + math.pi) % (2 * math.pi) - math.pi
    return round(total / (2 * math.pi))


def test_random_starts_avoid_obstacles_and_goal():
    env = gym.make("ptf/Pinball-v0", goal=(0.1, 0.1))
    polygons = [list(p) for p in load_config().polygons]
    starts = []
    for seed in range(10_000):
        obs, info = env.reset(seed=seed)
        assert obs[2] == 0.0 and obs[3] == 0.0 and info["is_success"] is False
        starts.append((env.unwrapped.x, env.unwrapped.y))
    unique = sorted(set(starts))
    free = env.unwrapped._free_starts  # the precomputed valid grid starts of this map and goal
    assert len(free) == 4938
    assert set(unique) <= set(free)
    assert 4150 < len(unique) < 4420  # 10,000 uniform draws of 4938: ≈ 4286 distinct expected
    for x, y in unique:
        assert round(x * 100) == pytest.approx(x * 100, abs=1e-9)  # on the 0.01 grid
        assert not ball_overlaps(x, y, R, polygons)  # the start's 17-point test
        assert math.hypot(x - 0.1, y - 0.1) >= 0.04
    xs, ys = np.array(unique).T
    dist = _edge_distances(xs, ys, polygons)
    # Independent check 1: no centre strictly inside any polygon (centres on an edge excluded).
    for x, y, d in zip(xs, ys, dist):
        if d > 1e-9:
            assert all(_winding_number(x, y, p) == 0 for p in polygons)
    # Independent check 2: the ball clears every edge, except at the few grid points where a
    # sharp vertex pokes between the start test's sample points (an accepted property of the rule,
    # 18 of the 4983 free grid points of this map; docs): there the centre is still outside.
    close = dist < R - 1e-9
    assert close.sum() <= 18
    assert close.mean() < 0.005


def test_bad_arguments_raise_value_error(tmp_path):
    cases = [
        (dict(goal=(1.2, 0.5)), "goal"),
        (dict(goal=(0.5, 0.83)), "goal"),  # inside the top obstacle
        (dict(goal=(0.005, 0.5)), "goal"),  # inside the left border wall
        (dict(goal="centre"), "goal"),
        (dict(start=(0.5, 0.75)), "start"),  # centre free, but the ball overlaps an obstacle
        (dict(start=(0.5, 0.83)), "start"),
        (dict(goal=(0.1, 0.1), start=(0.12, 0.1)), "start"),  # inside the goal circle
        (dict(start=(-0.5, 0.5)), "start"),
        (dict(reward="dense"), "reward"),
        (dict(render_mode="human"), "render_mode"),
        (dict(config=str(tmp_path / "missing.cfg")), "config"),
    ]
    bad = tmp_path / "bad.cfg"
    bad.write_text("ball 0.02\ntarget 0.9 0.2 0.04\npolygon 0 0 1 0 1\n")
    cases.append((dict(config=str(bad)), "config"))
    for kwargs, name in cases:
        with pytest.raises(ValueError, match=name):
            PinballEnv(**kwargs)


def test_same_seed_same_trajectory():
    def rollout(seed):
        env = gym.make("ptf/Pinball-v0", goal=(0.1, 0.1))
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(7)
        out = [obs]
        for _ in range(200):
            obs, *_ = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
            out.append(obs)
        return np.array(out)

    a, b, c = rollout(3), rollout(3), rollout(4)
    assert np.array_equal(a, b)
    assert not np.array_equal(a[0], c[0])


def test_observations_stay_in_the_space_and_check_env_passes():
    env = gym.make("ptf/Pinball-v0", goal=(0.1, 0.1))
    env.action_space.seed(0)
    env.reset(seed=0)
    speeds = []
    for _ in range(3000):
        obs, _, term, trunc, info = env.step(env.action_space.sample())
        assert obs.dtype == np.float32 and env.observation_space.contains(obs)
        assert isinstance(info["is_success"], bool)
        speeds.append(math.hypot(obs[2], obs[3]))
        if term or trunc:
            env.reset()
    assert max(speeds) > 1.0  # the walk really moved the ball about
    # A state beyond the bounds (e.g. a terminal position) is clamped in the observation only.
    assert env.observation_space.contains(env.unwrapped.set_state(1.01, 0.5, 3.0, -3.0))
    check_env(env.unwrapped)


def test_render_rgb_array():
    env = gym.make("ptf/Pinball-v0", goal=(0.1, 0.1), start=(0.6, 0.4), render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.shape == (400, 400, 3) and img.dtype == np.uint8
    assert tuple(img[400 - 40, 40]) == (220, 60, 50)  # the goal at (0.1, 0.1)
    assert tuple(img[400 - 160, 240]) == (40, 90, 210)  # the ball at (0.6, 0.4)
    assert tuple(img[400 - 332, 200]) == (60, 60, 70)  # inside the top obstacle (0.5, 0.83)
    assert tuple(img[200, 200]) == (240, 240, 240)  # free space at (0.5, 0.5)
