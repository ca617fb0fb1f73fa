"""`ciphernav/PyFlytNav-v0`: PyFlyt's quadrotor in PyBullet, flying the built-in world's
obstacle fields (the pyflyt extra, which `make test` installs)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("PyFlyt", reason="PyFlyt is not installed: `make setup` installs it "
                    "(pip install -e '.[pyflyt]' && pip install --no-deps pyflyt==0.29.0)")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from ciphernav.config import SimConfig  # noqa: E402
from ciphernav.sim import PYFLYT_ENV_ID  # noqa: E402
from ciphernav.sim.evaluation import evaluate_policy, record_frames, straight_policy  # noqa: E402
from ciphernav.sim.latency import Latency  # noqa: E402
from ciphernav.sim.obstacle_nav import ObstacleNavEnv  # noqa: E402
from ciphernav.sim.pyflyt_nav import PyFlytNavEnv, body_z_axis, pyflyt_factory  # noqa: E402

# Seed 3's field has an obstacle on the centre line: flying straight hits it in both worlds.
BLOCKED = 3


@pytest.fixture(scope="module")
def env():
    made = PyFlytNavEnv()
    yield made
    made.close()


def _fly(env: gym.Env, seed: int, actions: np.ndarray) -> tuple[list, list, dict]:
    obs, info = env.reset(seed=seed)
    frames, rewards = [obs], []
    for a in actions:
        obs, r, term, trunc, info = env.step(a)
        frames.append(obs)
        rewards.append(r)
        if term or trunc:
            break
    return frames, rewards, info


def test_the_env_is_registered_and_passes_gymnasiums_checker():
    made = gym.make(PYFLYT_ENV_ID)
    try:
        check_env(made.unwrapped, skip_render_check=True)
    finally:
        made.close()


def test_observations_are_three_50x50_uint8_frames_side_by_side(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space == ObstacleNavEnv().observation_space
    assert env.action_space == ObstacleNavEnv().action_space
    assert obs.shape == (1, 50, 150) and obs.dtype == np.uint8
    np.testing.assert_array_equal(obs[0, :, :50], obs[0, :, 100:])  # reset: one frame, thrice
    obs, *_ = env.step(np.zeros(2, np.float32))
    assert obs.shape == (1, 50, 150) and obs.dtype == np.uint8
    assert env.observation_space.contains(obs)
    assert set(info) >= {"is_success", "collision", "out_of_corridor", "distance", "clearance"}


def test_the_camera_sees_the_built_in_worlds_field_for_the_same_seed(env):
    """Same draws, same geometry, same camera model: the first frames differ only by the
    rasteriser's pixel rounding."""
    for seed in (BLOCKED, 11):
        ours, _ = env.reset(seed=seed)
        theirs, _ = ObstacleNavEnv().reset(seed=seed)
        diff = np.abs(ours.astype(int) - theirs.astype(int))
        assert diff.mean() < 8, (seed, diff.mean())


def test_the_same_seed_and_commands_fly_the_same_episode(env):
    actions = np.random.default_rng(0).uniform(-1, 1, (25, 2)).astype(np.float32)
    first = _fly(env, 5, actions)
    other = PyFlytNavEnv()
    try:
        second = _fly(other, 5, actions)
    finally:
        other.close()
    assert len(first[0]) == len(second[0]) > 1
    for a, b in zip(first[0], second[0]):
        np.testing.assert_array_equal(a, b)
    assert first[1] == second[1] and first[2] == second[2]
    third = _fly(env, 6, actions)
    assert any((a != b).any() for a, b in zip(first[0], third[0]))


def test_flying_straight_into_an_obstacle_ends_with_a_collision(env):
    frames, rewards, info = _fly(env, BLOCKED, np.zeros((200, 2), np.float32))
    assert info["collision"] and not info["is_success"] and not info["out_of_corridor"]
    assert rewards[-1] < -env.cfg.collision_penalty / 2
    builtin = _fly(ObstacleNavEnv(), BLOCKED, np.zeros((200, 2), np.float32))[2]
    assert builtin["collision"] and abs(info["distance"] - builtin["distance"]) < 1.0


def test_climbing_into_the_ceiling_is_a_collision_pybullet_reports(env):
    _, _, info = _fly(env, 0, np.tile([0.0, 1.0], (40, 1)).astype(np.float32))
    assert info["collision"] and not info["out_of_corridor"]
    assert env.pos[2] > env.cfg.ceiling - 2 * env.cfg.drone_radius


def test_commands_steer_the_drone_left_and_up_at_the_forward_speed(env):
    env.reset(seed=0)
    start = env.pos.copy()
    for _ in range(8):
        _, _, term, _, _ = env.step(np.array([0.5, 0.3], np.float32))
        assert not term
    moved = env.pos - start
    assert moved[1] > 0.3 and moved[2] > 0.2  # +y is left, +z up
    assert abs(moved[0] - 8 * env.cfg.dt * env.cfg.forward_speed) < 0.3


def test_hovering_commands_hold_the_height_in_cruise():
    """The vertical setpoint is turned into the body frame: a pitched drone does not sink."""
    open_field = PyFlytNavEnv(difficulty="easy", goal_distance=500.0, obstacle_free_start=499.0)
    try:
        open_field.reset(seed=0)
        for _ in range(30):
            open_field.step(np.zeros(2, np.float32))
        assert abs(open_field.pos[2] - open_field.cfg.start_height) < 0.1
    finally:
        open_field.close()


def test_body_z_axis_is_the_third_column_of_the_rotation():
    pybullet = pytest.importorskip("pybullet")
    for euler in np.random.default_rng(0).uniform(-1, 1, (5, 3)):
        quat = pybullet.getQuaternionFromEuler(euler.tolist())
        rotation = np.array(pybullet.getMatrixFromQuaternion(quat)).reshape(3, 3)
        np.testing.assert_allclose(body_z_axis(*euler), rotation[:, 2], atol=1e-12)


def test_unknown_options_and_bad_settings_are_refused():
    with pytest.raises(ValueError, match="unknown SimConfig option.*wind_speed"):
        PyFlytNavEnv(wind_speed=3.0)
    with pytest.raises(ValueError, match="multiple of 1/120"):
        PyFlytNavEnv(dt=0.013)
    with pytest.raises(ValueError, match="render_mode"):
        PyFlytNavEnv(render_mode="human")


def test_evaluation_flies_it_in_lockstep_and_under_latency():
    world = pyflyt_factory()
    assert world.name == "pyflyt"
    lockstep = evaluate_policy(straight_policy, 2, 0, world=world)
    late = evaluate_policy(straight_policy, 2, 0, world=world, latency=Latency(0.3))
    assert lockstep["episodes"] == late["episodes"] == 2
    # At 0.3 s a decision is asked every third step: fewer decisions than steps flown.
    assert late["decisions"] < 2 * late["mean_steps"] and late["held_steps"] > 0
    assert lockstep["decisions"] == 2 * lockstep["mean_steps"]


def test_the_rendered_view_shows_the_trail_and_the_predicted_plan():
    made = PyFlytNavEnv(render_mode="rgb_array")
    try:
        made.reset(seed=0)
        for _ in range(3):
            made.step(np.array([0.5, 0.0], np.float32))
        path = made.predict_path(np.array([[1.0, 0.0]] * 4))
        assert path.shape == (4, 3) and len(made.trail) == 4
        cfg = made.cfg
        step = np.array([cfg.forward_speed, cfg.max_lateral_speed, 0.0]) * cfg.dt
        np.testing.assert_allclose(path[-1], made.pos + 4 * step)  # commanded velocities
        view, plain = made.render(path), made.render()
        assert view is not None and plain is not None and view.dtype == np.uint8
        assert view.shape == plain.shape and view.shape[2] == 3
        assert (view != plain).any()  # the plan's dots
    finally:
        made.close()


def test_frames_are_recorded_in_pyflyt_for_calibration():
    frames = record_frames(straight_policy, [100_000, 100_001], every=2,
                           config=SimConfig(max_steps=5), world=pyflyt_factory())
    assert frames.shape == (2 * 3, 1, 50, 150) and frames.dtype == np.uint8  # steps 0, 2, 4
