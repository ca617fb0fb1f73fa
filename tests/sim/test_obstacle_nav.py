import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import ciphernav.sim  # noqa: F401  (registers the environment)
from ciphernav.config import SimConfig
from ciphernav.sim import ENV_ID
from ciphernav.sim.obstacle_nav import ObstacleNavEnv
from ciphernav.sim.world import BOX, COLUMN, Obstacles, clearance, clearances


def _field(*rows: tuple) -> Obstacles:
    """Obstacles from (kind, cx, cy, rx, ry, z0, z1) rows."""
    cols = list(zip(*rows)) if rows else [[] for _ in range(7)]
    kind = np.array(cols[0], dtype=np.int64)
    return Obstacles(kind, *(np.array(c, dtype=float) for c in cols[1:]))


def test_env_passes_gymnasium_checker():
    check_env(ObstacleNavEnv(), skip_render_check=True)


def test_registered_env_makes_with_options():
    env = gym.make(ENV_ID, difficulty="hard")
    assert env.unwrapped.cfg.difficulty == "hard"


def test_unknown_option_is_refused_with_its_name():
    with pytest.raises(ValueError, match="wind_speed"):
        ObstacleNavEnv(wind_speed=3.0)


def test_unknown_difficulty_is_refused():
    with pytest.raises(ValueError, match="difficulty"):
        ObstacleNavEnv(difficulty="insane")


def test_observation_shape_dtype_and_initial_stack():
    env = ObstacleNavEnv()
    obs, info = env.reset(seed=3)
    assert obs.shape == (1, 50, 150) and obs.dtype == np.uint8
    assert env.observation_space.contains(obs)
    np.testing.assert_array_equal(obs[0, :, :50], obs[0, :, 50:100])
    np.testing.assert_array_equal(obs[0, :, :50], obs[0, :, 100:])
    assert set(info) >= {"is_success", "collision"}


def test_stack_shifts_left_and_appends_newest_frame():
    env = ObstacleNavEnv()
    obs0, _ = env.reset(seed=5)
    obs1, *_ = env.step(np.array([0.5, 0.0], np.float32))
    np.testing.assert_array_equal(obs1[0, :, :100], obs0[0, :, 50:])


def test_same_seed_gives_same_episode():
    def run(seed: int) -> list:
        env = ObstacleNavEnv()
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for k in range(30):
            obs, r, *_ = env.step(np.array([np.sin(k), np.cos(k)], np.float32) * 0.5)
            out.append(obs)
            out.append(r)
        return out

    a, b, c = run(11), run(11), run(12)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not all(np.array_equal(x, y) for x, y in zip(a, c))


def test_wrong_action_shape_is_refused():
    env = ObstacleNavEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(3))


def test_forced_collision_terminates_with_penalty():
    env = ObstacleNavEnv()
    env.reset(seed=0)
    env.obstacles = _field((COLUMN, 2.0, 0.0, 0.5, 0.5, 0.0, 5.0))
    for _ in range(20):
        _, reward, term, trunc, info = env.step(np.zeros(2, np.float32))
        if term:
            break
    assert term and info["collision"] and not info["is_success"]
    assert reward < -env.cfg.collision_penalty + 1.0


def test_reaching_the_goal_succeeds_with_bonus():
    env = ObstacleNavEnv(goal_distance=12.0)
    env.reset(seed=0)
    env.obstacles = _field()
    steps, term = 0, False
    while not term:
        _, reward, term, trunc, info = env.step(np.zeros(2, np.float32))
        steps += 1
    assert info["is_success"] and not info["collision"]
    assert reward > env.cfg.goal_bonus - 1.0
    assert steps == int(np.ceil(12.0 / (env.cfg.forward_speed * env.cfg.dt) - 1e-9))


def test_leaving_the_corridor_terminates():
    env = ObstacleNavEnv()
    env.reset(seed=0)
    env.obstacles = _field()
    for _ in range(200):
        *_, term, trunc, info = env.step(np.array([1.0, 0.0], np.float32))
        if term:
            break
    assert info["out_of_corridor"] and not info["is_success"]


def test_truncation_at_step_limit():
    env = ObstacleNavEnv(max_steps=5)
    env.reset(seed=0)
    env.obstacles = _field()
    for _ in range(5):
        *_, term, trunc, _ = env.step(np.zeros(2, np.float32))
    assert trunc and not term


def test_camera_sees_an_obstacle_ahead_as_near():
    env = ObstacleNavEnv()
    env.reset(seed=0)
    env.obstacles = _field((BOX, 5.0, 0.0, 0.5, 1.0, 0.0, 5.0))
    depth = env.camera.depth(env.obstacles, env.pos)
    assert depth[25, 25] == pytest.approx(4.5, abs=1e-4)
    env.obstacles = _field()
    assert env.camera.depth(env.obstacles, env.pos)[25, 25] == pytest.approx(SimConfig.max_depth)


def test_rgb_render_shows_camera_and_map():
    env = ObstacleNavEnv(render_mode="rgb_array")
    env.reset(seed=2)
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.shape[1] > img.shape[0]


def test_straight_flight_mostly_fails_at_default_difficulty():
    from ciphernav.sim.evaluation import evaluate_policy, straight_policy

    result = evaluate_policy(straight_policy, episodes=40, seed=0)
    assert result["success_rate"] < 0.3


def _distance(o: Obstacles, i: int, p: np.ndarray) -> float:
    """Distance from p to obstacle i, one obstacle at a time (the reference)."""
    dx, dy = p[0] - o.cx[i], p[1] - o.cy[i]
    if o.kind[i] == COLUMN:
        flat = max(np.hypot(dx, dy) - o.rx[i], 0.0)
    else:
        flat = np.hypot(max(abs(dx) - o.rx[i], 0.0), max(abs(dy) - o.ry[i], 0.0))
    return float(np.hypot(flat, max(o.z0[i] - p[2], p[2] - o.z1[i], 0.0)))


def test_the_clearance_of_many_points_equals_each_points_nearest_obstacle():
    env = ObstacleNavEnv()
    env.reset(seed=3)
    obs = env.obstacles
    rng = np.random.default_rng(0)
    for x in (9.0, 20.0, 35.0, 50.0):
        y, z = rng.uniform(-6, 6, 50), rng.uniform(0, 5, 50)
        got = clearances(obs, x, y, z, 1.0)
        points = [np.array([x, a, b]) for a, b in zip(y, z)]
        want = [min([1.0] + [_distance(obs, i, p) for i in range(len(obs))]) for p in points]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
        assert [clearance(obs, p, 1.0) for p in points] == list(got)
