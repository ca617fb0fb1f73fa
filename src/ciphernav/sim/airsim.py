"""`ciphernav/AirSimNav-v0`: the drone flies in a running AirSim-compatible simulator.

## Description
The paper's drone flew in Microsoft AirSim on Unreal Engine; this environment flies a multirotor
in a simulator that speaks AirSim's RPC protocol (Cosys-AirSim, the maintained fork), through the
`cosysairsim` client (`pip install 'ciphernav[airsim]'`). The world is whatever map the
simulator has loaded: the drone takes off where the simulator spawns it, flies forward along its
start heading at a constant speed and steers with lateral and vertical velocity commands; it
must cover the goal distance without touching anything. The policy sees exactly what it sees in
the built-in world (`ciphernav/ObstacleNav-v0`), so a teacher trained in one flies in the other.

## Action space
`Box(-1, 1, (2,), float32)`, scaled as in the built-in world:

| index | command | scaled to | sent as (body frame, NED) |
|---|---|---|---|
| 0 | lateral velocity (+ = left) | `max_lateral_speed` m/s | `vy = -lateral` |
| 1 | vertical velocity (+ = up) | `max_vertical_speed` m/s | `vz = -vertical` |

with `vx = forward_speed`, for one control period `dt` (moveByVelocityBodyFrame, all degrees of
freedom, yaw rate 0 so the heading holds). The simulator's flight controller does the velocity
tracking that the built-in world models with `velocity_time_constant`.

## Observation space
`Box(0, 255, (1, 50, 150), uint8)`: the last 3 depth frames side by side, oldest on the left, as
in the built-in world. Each frame is the camera's float depth image (`depth_image`, DepthPerspective
by default), sampled at the centres of a 50x50 grid when the simulator's camera has another size
(what a 50x50 camera would see: the built-in camera casts one ray per pixel), then clipped at
`max_depth` and scaled so 0 is at the camera and 255 is far; depth the simulator cannot measure
(infinite or NaN, e.g. sky) reads as far. Set the camera's field of view to 90 degrees in
settings.json to match the built-in camera. At reset the stack holds the first frame three times.

## Rewards
| term | value |
|---|---|
| forward progress | `progress_reward` per metre flown along the start heading (horizontal) |
| collision | `-collision_penalty`, episode ends |
| reaching `goal_distance` along the start heading | `+goal_bonus`, episode ends |
| jerky commands | `-jerk_penalty * ||a_t - a_{t-1}||^2` |

The built-in world's clearance term is absent: the simulator reports contacts, not the distance
to the nearest obstacle.

## Episode end
`terminated` on a collision or on reaching the goal; `truncated` after `max_steps`. A collision
is a contact the simulator reports after take-off (its time stamp is later than the one read at
reset), so resting on the ground before take-off does not count. `info` holds `is_success`,
`collision`, `out_of_corridor` (always False: there is no corridor, the key is kept so that code
reading the built-in world's info reads this one alike) and `distance` (metres along the start
heading).

## Reset
reset, enableApiControl, armDisarm (the simulator drops both on reset), take-off (with the
simulation running, else it would never finish), the start pose and collision stamp, then the
simulation is paused again when `pause_stepping` is on. The seed seeds `np_random` only: the
world is the simulator's, the same every episode.

## Options
Every field of `ciphernav.config.SimConfig` (speeds, `dt`, `max_steps`, `max_depth`, the reward
terms, `goal_distance`; the built-in world's geometry is unused) and of
`ciphernav.config.AirSimConfig` (host, port, vehicle, camera, depth image, stepping, timeouts)
is an environment option; an unknown option is an error. The simulator must answer at
`host:port` when the environment is made: else `AirSimConnectionError`, within
`connect_timeout` seconds.
"""

from __future__ import annotations

import asyncio
import dataclasses
import functools
import math
import socket
import time
from typing import Any

import gymnasium as gym
import numpy as np

from ciphernav.config import AirSimConfig, SimConfig, from_dict, to_dict
from ciphernav.sim.evaluation import EnvFactory
from ciphernav.sim.frames import FrameStack, depth_to_uint8
from ciphernav.sim.rules import step_reward, validated_action

START_HINT = ("start the simulator (Cosys-AirSim: the Unreal project or a packaged binary with a "
              "multirotor in settings.json) or pass --airsim-host/--airsim-port")
# The first image after start-up or reset can come back empty; a few more requests fix it.
IMAGE_ATTEMPTS = 3


class AirSimError(RuntimeError):
    """The AirSim world cannot be flown: the client is missing or the simulator misbehaves."""


class AirSimConnectionError(AirSimError, ConnectionError):
    """No AirSim-compatible simulator answers at the configured address."""


def _client_module() -> Any:
    """The `cosysairsim` package, imported only when a simulator is to be flown."""
    try:
        import cosysairsim  # noqa: PLC0415 - optional extra
    except ImportError as exc:
        raise AirSimError("the AirSim world needs the Cosys-AirSim client: "
                          "pip install 'ciphernav[airsim]'") from exc
    return cosysairsim


def probe(host: str, port: int, timeout: float) -> None:
    """Raise `AirSimConnectionError` unless a msgpack-rpc server at `host:port` answers `ping`
    with true within `timeout` seconds.

    Why: the client library retries a refused connection and then waits up to its call timeout
    for an answer, so a missing or wrong server would look like a hang; this probe fails fast
    and names the address.
    """
    import msgpack  # noqa: PLC0415 - installed with the client (airsim extra)

    address = f"{host}:{port}"
    deadline = time.monotonic() + timeout
    try:
        with socket.create_connection((host, port), timeout=timeout) as sock:
            sock.sendall(msgpack.packb([0, 0, "ping", []]))
            unpacker = msgpack.Unpacker()
            while True:
                sock.settimeout(max(deadline - time.monotonic(), 1e-3))
                data = sock.recv(65536)
                if not data:
                    raise ConnectionError("the server closed the connection")
                unpacker.feed(data)
                for message in unpacker:
                    if message != [1, 0, None, True]:
                        raise AirSimConnectionError(
                            f"the server at {address} is not an AirSim simulator (ping answered "
                            f"{message!r}); {START_HINT}")
                    return
    except AirSimConnectionError:
        raise
    except TimeoutError as exc:
        raise AirSimConnectionError(f"no AirSim simulator answers at {address} within "
                                    f"{timeout:g} s; {START_HINT}") from exc
    except (OSError, ValueError) as exc:
        raise AirSimConnectionError(f"no AirSim simulator answers at {address} ({exc}); "
                                    f"{START_HINT}") from exc


def _open_event_loop() -> None:
    """Give this thread an open asyncio loop before a client is made.

    Why: the client runs every call on the thread's current asyncio loop (through tornado); one
    that other asyncio code closed and left behind would fail each call with "Event loop is
    closed".
    """
    policy = asyncio.get_event_loop_policy()
    try:
        closed = policy.get_event_loop().is_closed()
    except RuntimeError:  # none set, e.g. after asyncio.run()
        closed = True
    if closed:
        policy.set_event_loop(policy.new_event_loop())


def resize_nearest(depth: np.ndarray, size: int) -> np.ndarray:
    """`depth` (h, w) sampled at the centres of a size x size grid (unchanged if already so)."""
    h, w = depth.shape
    rows = ((np.arange(size) + 0.5) * h / size).astype(int)
    cols = ((np.arange(size) + 0.5) * w / size).astype(int)
    return depth[np.ix_(rows, cols)]


def yaw_of(q: Any) -> float:
    """Heading (rad, about NED's down axis) of a cosysairsim Quaternionr."""
    return math.atan2(2.0 * (q.w_val * q.z_val + q.x_val * q.y_val),
                      1.0 - 2.0 * (q.y_val ** 2 + q.z_val ** 2))


class AirSimNavEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        config: SimConfig | None = None,
        airsim: AirSimConfig | None = None,
        render_mode: str | None = None,
        **options: Any,
    ) -> None:
        sim_names = {f.name for f in dataclasses.fields(SimConfig)}
        self.cfg = from_dict(SimConfig, {**to_dict(config or SimConfig()),
                                         **{k: v for k, v in options.items() if k in sim_names}})
        self.airsim = from_dict(AirSimConfig, {
            **to_dict(airsim or AirSimConfig()),
            **{k: v for k, v in options.items() if k not in sim_names}})
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}: only 'rgb_array' is supported")
        self.render_mode = render_mode
        s = self.cfg.frame_size
        self.observation_space = gym.spaces.Box(0, 255, (1, s, s * self.cfg.stack), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.stack = FrameStack(self.cfg.stack, s, s)
        self._obs: np.ndarray | None = None
        self.last_action = np.zeros(2)
        self.steps = 0
        self.distance = 0.0
        self._start = np.zeros(3)
        self._heading = np.array([1.0, 0.0, 0.0])
        self._collision_stamp = 0
        self.client: Any = None

        air = _client_module()
        a = self.airsim
        probe(a.host, a.port, a.connect_timeout)
        self._air = air
        _open_event_loop()
        self.client = air.MultirotorClient(ip=a.host, port=a.port, timeout_value=a.rpc_timeout)
        try:
            self._check_versions()
        except AirSimError:
            self.client.client.close()
            raise
        image_type = getattr(air.ImageType, a.depth_image)
        self._request = air.ImageRequest(a.camera, image_type, pixels_as_float=True,
                                         compress=False)
        self._yaw_mode = air.YawMode(is_rate=True, yaw_or_rate=0.0)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise ValueError("AirSimNav-v0 takes its options when it is made, not at reset")
        c, v = self.client, self.airsim.vehicle
        c.reset()
        c.enableApiControl(True, v)
        c.armDisarm(True, v)
        if self.airsim.pause_stepping:
            c.simPause(False)
        c.takeoffAsync(vehicle_name=v).get()  # get(), unlike join(), raises the server's error
        state = c.getMultirotorState(v).kinematics_estimated
        self._start = self._vector(state.position)
        yaw = yaw_of(state.orientation)
        self._heading = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        self._collision_stamp = c.simGetCollisionInfo(v).time_stamp
        if self.airsim.pause_stepping:
            c.simPause(True)
        self.last_action = np.zeros(2)
        self.steps = 0
        self.distance = 0.0
        self._obs = self.stack.reset(self._frame())
        return self._obs, self._info(False, False)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        a = validated_action(action)
        cfg, c, v = self.cfg, self.client, self.airsim.vehicle
        lateral, vertical = a * np.array([cfg.max_lateral_speed, cfg.max_vertical_speed])
        move = c.moveByVelocityBodyFrameAsync(
            float(cfg.forward_speed), float(-lateral), float(-vertical), float(cfg.dt),
            self._air.DrivetrainType.MaxDegreeOfFreedom, self._yaw_mode, v)
        if self.airsim.pause_stepping:
            c.simContinueForTime(float(cfg.dt))
        else:
            move.get()
        self.steps += 1

        position = self._vector(c.getMultirotorState(v).kinematics_estimated.position)
        distance = float((position - self._start) @ self._heading)
        contact = c.simGetCollisionInfo(v)
        collision = bool(contact.has_collided and contact.time_stamp > self._collision_stamp)
        success = bool(distance >= cfg.goal_distance and not collision)

        reward = step_reward(cfg, distance - self.distance, a, self.last_action, collision,
                             success)
        self.distance = distance
        self.last_action = a
        terminated = collision or success
        truncated = bool(self.steps >= cfg.max_steps and not terminated)
        self._obs = self.stack.push(self._frame())
        return self._obs, float(reward), terminated, truncated, self._info(success, collision)

    def render(self) -> np.ndarray | None:
        """The stacked depth frames as a grey RGB image: what the policy sees."""
        if self.render_mode != "rgb_array" or self._obs is None:
            return None
        return np.repeat(self._obs[0][:, :, None], 3, axis=2)

    def close(self) -> None:
        """Let the simulation run again and hand the vehicle back, then drop the connection."""
        if self.client is None:
            return
        from msgpackrpc.error import RPCError  # noqa: PLC0415 - optional extra

        try:
            if self.airsim.pause_stepping:
                self.client.simPause(False)
            self.client.enableApiControl(False, self.airsim.vehicle)
        except RPCError:
            pass  # the simulator is gone already: nothing left to hand back
        finally:
            self.client.client.close()
            self.client = None

    def _check_versions(self) -> None:
        """Refuse a simulator whose RPC API this client does not speak (or the reverse)."""
        c, address = self.client, f"{self.airsim.host}:{self.airsim.port}"
        server, need_client = c.getServerVersion(), c.getMinRequiredClientVersion()
        client, need_server = c.getClientVersion(), c.getMinRequiredServerVersion()
        if server < need_server or client < need_client:
            raise AirSimError(
                f"the simulator at {address} speaks API version {server} (needs a client >= "
                f"{need_client}); this cosysairsim client speaks {client} (needs a server >= "
                f"{need_server}): install matching Cosys-AirSim and cosysairsim releases")

    def _frame(self) -> np.ndarray:
        """The camera's depth image as one uint8 frame of the stack."""
        for _ in range(IMAGE_ATTEMPTS):
            (image,) = self.client.simGetImages([self._request], self.airsim.vehicle)
            h, w = image.height, image.width
            if h > 0 and w > 0 and len(image.image_data_float) == h * w:
                break
        else:
            raise AirSimError(
                f"camera {self.airsim.camera!r} of vehicle {self.airsim.vehicle!r} returned no "
                f"{self.airsim.depth_image} image in {IMAGE_ATTEMPTS} tries: check the names "
                "in the simulator's settings.json")
        depth: np.ndarray = np.asarray(image.image_data_float, np.float32).reshape(h, w)
        far = self.cfg.max_depth
        depth = np.nan_to_num(depth, nan=far, posinf=far, neginf=far)
        return depth_to_uint8(resize_nearest(depth, self.cfg.frame_size), far)

    @staticmethod
    def _vector(v: Any) -> np.ndarray:
        return np.array([v.x_val, v.y_val, v.z_val], dtype=np.float64)

    def _info(self, success: bool, collision: bool) -> dict[str, Any]:
        return {
            "is_success": bool(success),
            "collision": bool(collision),
            "out_of_corridor": False,
            "distance": float(self.distance),
        }


def airsim_factory(airsim: AirSimConfig | None = None) -> EnvFactory:
    """The AirSim world at `airsim`'s address: one environment at a time (one vehicle)."""
    return EnvFactory("airsim", functools.partial(AirSimNavEnv, airsim=airsim or AirSimConfig()),
                      max_envs=1)

