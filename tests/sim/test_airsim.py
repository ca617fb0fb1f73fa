"""The AirSim adapter against a fake simulator on loopback, through the real cosysairsim client."""

from __future__ import annotations

import asyncio
import math
import socket
import time

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("cosysairsim", reason="the AirSim client is not installed: "
                    "pip install -e '.[airsim]' to test the adapter against a fake simulator")

from fake_airsim import FakeAirSim  # noqa: E402
from gymnasium.utils.env_checker import check_env  # noqa: E402

from ciphernav.config import AirSimConfig, SimConfig  # noqa: E402
from ciphernav.sim import AIRSIM_ENV_ID  # noqa: E402
from ciphernav.sim.airsim import (  # noqa: E402
    AirSimConnectionError,
    AirSimError,
    AirSimNavEnv,
    airsim_factory,
)
from ciphernav.sim.evaluation import evaluate_policy, straight_policy  # noqa: E402
from ciphernav.sim.frames import depth_to_uint8  # noqa: E402

SIM = SimConfig()
CONNECT_CALLS = ["ping", "getServerVersion", "getMinRequiredClientVersion"]
RESET_CALLS = ["reset", "enableApiControl", "armDisarm", "simPause", "takeoff",
               "getMultirotorState", "simGetCollisionInfo", "simPause", "simGetImages"]
STEP_CALLS = ["moveByVelocityBodyFrame", "simContinueForTime", "getMultirotorState",
              "simGetCollisionInfo", "simGetImages"]


def _ramp(h: int = 50, w: int = 50) -> np.ndarray:
    """A depth image from 0 m (top) to 2 * max_depth (bottom): every uint8 level appears."""
    return np.repeat(np.linspace(0.0, 2 * SIM.max_depth, h, dtype=np.float32)[:, None], w, 1)


@pytest.fixture
def fake():
    with FakeAirSim(_ramp(), obstacle=30.0) as sim:
        yield sim


def _env(fake: FakeAirSim, **options) -> AirSimNavEnv:
    return AirSimNavEnv(port=fake.port, **options)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_observation_is_three_stacked_50x50_uint8_depth_frames(fake):
    env = _env(fake)
    obs, info = env.reset(seed=0)
    assert obs.shape == (1, 50, 150) and obs.dtype == np.uint8
    assert env.observation_space.contains(obs)
    frame = depth_to_uint8(_ramp(), SIM.max_depth)
    np.testing.assert_array_equal(obs[0], np.tile(frame, (1, 3)))
    assert set(info) >= {"is_success", "collision", "out_of_corridor", "distance"}
    env.close()


def test_depth_is_requested_as_an_uncompressed_float_perspective_image_of_the_named_camera(fake):
    env = _env(fake, camera="front_left", vehicle="Drone7")
    env.reset()
    (requests, vehicle), = [p for m, p in fake.calls if m == "simGetImages"]
    assert vehicle == "Drone7"
    assert requests[0]["camera_name"] == "front_left"
    assert requests[0]["image_type"] == 2  # ImageType.DepthPerspective
    assert requests[0]["pixels_as_float"] is True and requests[0]["compress"] is False
    env.close()


def test_planar_depth_can_be_asked_for_instead(fake):
    env = _env(fake, depth_image="DepthPlanar")
    env.reset()
    (requests, _), = [p for m, p in fake.calls if m == "simGetImages"]
    assert requests[0]["image_type"] == 1  # ImageType.DepthPlanar
    env.close()


def test_unknown_depth_image_is_refused():
    with pytest.raises(ValueError, match="Scene"):
        AirSimConfig(depth_image="Scene")


def test_rendering_shows_the_stacked_frames_the_policy_sees(fake):
    env = _env(fake, render_mode="rgb_array")
    obs, _ = env.reset()
    image = env.render()
    assert image.shape == (50, 150, 3) and image.dtype == np.uint8
    np.testing.assert_array_equal(image[:, :, 1], obs[0])
    env.close()


def test_a_larger_camera_image_is_sampled_down_to_50x50_at_pixel_centres():
    depth = np.kron(_ramp(), np.ones((3, 2), np.float32))  # 150 x 100, 3x2 blocks
    with FakeAirSim(depth) as sim:
        env = AirSimNavEnv(port=sim.port)
        obs, _ = env.reset()
        env.close()
    np.testing.assert_array_equal(obs[0, :, :50], depth_to_uint8(_ramp(), SIM.max_depth))


def test_depth_the_simulator_cannot_measure_reads_as_far():
    depth = np.full((50, 50), np.inf, np.float32)
    depth[0, 0] = np.nan
    with FakeAirSim(depth) as sim:
        env = AirSimNavEnv(port=sim.port)
        obs, _ = env.reset()
        env.close()
    assert (obs == 255).all()


def test_actions_are_sent_as_body_frame_velocities_scaled_like_the_built_in_world(fake):
    env = _env(fake)
    env.reset()
    env.step(np.array([1.0, -0.5], np.float32))  # full left, half down
    env.step(np.array([-3.0, 2.0], np.float32))  # clipped to full right, full up
    moves = [p for m, p in fake.calls if m == "moveByVelocityBodyFrame"]
    vx, vy, vz, duration, drivetrain, yaw_mode, vehicle = moves[0]
    assert (vx, vy, vz) == pytest.approx((SIM.forward_speed, -SIM.max_lateral_speed,
                                          0.5 * SIM.max_vertical_speed))
    assert duration == pytest.approx(SIM.dt)
    assert drivetrain == 0 and yaw_mode == {"is_rate": True, "yaw_or_rate": 0.0}
    assert vehicle == ""
    assert moves[1][:3] == pytest.approx([SIM.forward_speed, SIM.max_lateral_speed,
                                          -SIM.max_vertical_speed])
    env.close()


def test_pause_stepping_advances_the_simulation_by_exactly_one_control_period(fake):
    env = _env(fake)
    env.reset()
    before = len(fake.calls)
    env.step(np.zeros(2, np.float32))
    assert fake.methods()[before:] == STEP_CALLS
    assert fake.calls[before + 1][1] == [pytest.approx(SIM.dt)]
    assert fake.paused
    env.close()
    assert not fake.paused  # closing lets the simulation run again


def test_real_time_stepping_never_pauses_the_simulation(fake):
    env = _env(fake, pause_stepping=False)
    env.reset()
    env.step(np.zeros(2, np.float32))
    assert "simPause" not in fake.methods() and "simContinueForTime" not in fake.methods()
    assert env.distance == pytest.approx(SIM.forward_speed * SIM.dt, rel=1e-5)
    env.close()


def test_reset_takes_off_again_after_the_simulator_drops_api_control_and_arming(fake):
    env = _env(fake)
    env.reset()
    env.step(np.zeros(2, np.float32))
    start = len(fake.calls)
    env.reset()
    assert fake.methods()[:len(CONNECT_CALLS + RESET_CALLS)] == CONNECT_CALLS + RESET_CALLS
    assert fake.methods()[start:] == RESET_CALLS
    pauses = [p for m, p in fake.calls[start:] if m == "simPause"]
    assert pauses == [[False], [True]]  # running for take-off, paused for stepping
    assert fake.calls[start + 1][1] == [True, ""] and fake.calls[start + 2][1] == [True, ""]
    env.close()


def test_collision_ends_the_episode_with_the_penalty():
    with FakeAirSim(_ramp(), obstacle=1.0) as sim:  # 4 m/s * 0.1 s: hit on the third step
        env = AirSimNavEnv(port=sim.port)
        env.reset()
        results = [env.step(np.zeros(2, np.float32)) for _ in range(3)]
        env.close()
    assert [r[2] for r in results] == [False, False, True]
    _, reward, _, truncated, info = results[-1]
    assert info["collision"] and not info["is_success"] and not truncated
    assert reward == pytest.approx(SIM.progress_reward * 0.4 - SIM.collision_penalty, abs=1e-5)


def test_resting_on_the_ground_before_take_off_is_not_a_collision(fake):
    env = _env(fake)
    env.reset()
    _, _, terminated, _, info = env.step(np.zeros(2, np.float32))
    assert not terminated and not info["collision"]
    env.close()


def test_progress_is_measured_along_the_start_heading_and_the_goal_pays_the_bonus():
    with FakeAirSim(_ramp(), yaw=math.radians(120)) as sim:
        env = AirSimNavEnv(port=sim.port, goal_distance=1.0)
        env.reset()
        rewards, infos = [], []
        for _ in range(3):
            _, r, terminated, _, info = env.step(np.zeros(2, np.float32))
            rewards.append(r)
            infos.append(info)
        env.close()
    step = SIM.forward_speed * SIM.dt
    assert [i["distance"] for i in infos] == pytest.approx([step, 2 * step, 3 * step], rel=1e-5)
    assert rewards[0] == pytest.approx(SIM.progress_reward * step, rel=1e-4)
    assert terminated and infos[-1]["is_success"] and not infos[-1]["collision"]
    assert rewards[-1] == pytest.approx(SIM.progress_reward * step + SIM.goal_bonus, rel=1e-4)


def test_jerky_commands_are_penalised_as_in_the_built_in_world(fake):
    env = _env(fake)
    env.reset()
    _, smooth, *_ = env.step(np.zeros(2, np.float32))
    _, jerky, *_ = env.step(np.array([1.0, 1.0], np.float32))
    assert smooth - jerky == pytest.approx(2 * SIM.jerk_penalty, abs=1e-5)
    env.close()


def test_episode_is_truncated_after_max_steps(fake):
    env = _env(fake, max_steps=2)
    env.reset()
    assert not env.step(np.zeros(2, np.float32))[3]
    assert env.step(np.zeros(2, np.float32))[3]
    env.close()


def test_env_passes_gymnasium_checker(fake):
    env = _env(fake)
    check_env(env, skip_render_check=True)
    env.close()


def test_registered_env_makes_with_sim_and_airsim_options(fake):
    env = gym.make(AIRSIM_ENV_ID, port=fake.port, camera="bottom_center", max_steps=7)
    assert env.unwrapped.airsim.camera == "bottom_center" and env.unwrapped.cfg.max_steps == 7
    env.close()


def test_unknown_option_is_refused_with_its_name(fake):
    with pytest.raises(ValueError, match="wind_speed"):
        _env(fake, wind_speed=3.0)


def test_a_simulator_that_needs_a_newer_client_is_refused(fake):
    fake.min_client_version = 99
    with pytest.raises(AirSimError, match="needs a client >= 99"):
        _env(fake)


def test_no_simulator_at_the_address_fails_fast_naming_it_and_the_flags():
    port = _free_port()
    start = time.monotonic()
    with pytest.raises(AirSimConnectionError) as err:
        AirSimNavEnv(port=port)
    assert time.monotonic() - start < 3.0
    assert f"127.0.0.1:{port}" in str(err.value)
    assert "--airsim-host/--airsim-port" in str(err.value)


def test_a_server_that_is_not_airsim_is_named_as_such(fake):
    fake.rpc_ping = lambda: False
    with pytest.raises(AirSimConnectionError, match="not an AirSim simulator"):
        _env(fake)


def test_a_listener_that_never_answers_times_out_instead_of_hanging():
    with socket.socket() as silent:  # accepts connections (backlog) but never reads
        silent.bind(("127.0.0.1", 0))
        silent.listen(1)
        port = silent.getsockname()[1]
        start = time.monotonic()
        with pytest.raises(AirSimConnectionError, match=f"127.0.0.1:{port} within 0.5 s"):
            AirSimNavEnv(port=port, connect_timeout=0.5)
        assert time.monotonic() - start < 2.0


def test_evaluation_flies_airsim_episodes_one_after_another_on_one_connection():
    with FakeAirSim(_ramp(), obstacle=0.5) as sim:
        world = airsim_factory(AirSimConfig(port=sim.port))
        result = evaluate_policy(straight_policy, episodes=3, seed=0, world=world)
    assert result["episodes"] == 3 and result["collision_rate"] == 1.0
    assert result["mean_steps"] == 2.0
    assert sim.connections == 2  # the probe, then the client
    assert sim.methods().count("reset") == 3


def test_the_client_works_after_other_code_closed_this_threads_event_loop(fake):
    left_behind = asyncio.new_event_loop()
    asyncio.set_event_loop(left_behind)
    left_behind.close()
    env = _env(fake)
    obs, _ = env.reset()
    assert obs.shape == (1, 50, 150)
    env.close()

