"""`ciphernav/PyFlytNav-v0`: a PyFlyt quadrotor flies the obstacle corridor in PyBullet.

## Description
The built-in world (`ciphernav/ObstacleNav-v0`) with real flight dynamics: a PyFlyt 0.29 QuadX
(the Crazyflie 2.x model: motors, drag, its cascaded PID flight controller) flies in a PyBullet
scene run headless (`p.DIRECT`, TinyRenderer for the camera). The scene is the built-in world's
obstacle field for the same seed (`sim.world.generate` from the episode's `np_random`, the same
draws as ObstacleNav-v0): columns as PyBullet cylinders from floor to ceiling, boxes as PyBullet
boxes standing on the floor or hanging from the ceiling, plus the floor (PyFlyt's plane at
z = 0), a ceiling slab at z = `ceiling` and the corridor's side walls at |y| =
`corridor_half_width`. The drone starts at (0, 0, `start_height`) already flying forward at
`forward_speed` (as in the built-in world), its pitch and its flight controller's velocity
integrators set to what straight flight at that speed needs (found by flying 3 s straight when
the environment is made, so an episode does not start with the drone sinking while they wind
up; computed once per process for each speed, height and `dt`), and must reach x =
`goal_distance` without touching anything. Install it with `pip install 'ciphernav[pyflyt]'`,
then PyFlyt itself with `pip install --no-deps pyflyt==0.29.0` (`make setup` does both; see
pyproject.toml).

## Action space
`Box(-1, 1, (2,), float32)`, scaled as in the built-in world:

| index | command | scaled to |
|---|---|---|
| 0 | lateral velocity (+ = left, +y) | `max_lateral_speed` m/s |
| 1 | vertical velocity (+ = up, +z) | `max_vertical_speed` m/s |

with forward velocity `forward_speed` (+x) and yaw rate 0, held for one control period `dt`.
They go to PyFlyt's velocity flight mode 6 (setpoint vx, vy, yaw rate, vz, ground frame; the
flight controller runs at 120 Hz, the physics at 240 Hz). Mode 6 tracks its vertical setpoint
as the body frame's vertical velocity, so that a pitched drone flying forward would sink; at
every controller tick the vertical setpoint is the wanted ground velocity's component along the
body's z axis (R^T v), which makes the commanded ground velocity the one tracked. The flight
controller does the velocity tracking that the built-in world models with
`velocity_time_constant` (unused here).

## Observation space
`Box(0, 255, (1, 50, 150), uint8)`, as in the built-in world: the last 3 depth frames side by
side, oldest on the left. Each frame is rendered after the control period by a camera at the
drone's centre, horizon-locked (a gimbal: no roll or pitch) and looking along the drone's
heading: `frame_size` x `frame_size` pixels, `camera_fov_deg` field of view, the depth buffer
turned into planar depth (near 0.05 m), clipped at `max_depth` and scaled so 0 is at the camera
and 255 is far. At reset the stack holds the first frame three times.

## Rendering
`render_mode="rgb_array"`: `render(plan_path)` is the built-in world's view (the current depth
frame coloured, beside the top-down map of the obstacle field with the drone's trail and
`plan_path`, if given). `predict_path(commands)` is the path a plan predicts: each commanded
velocity (what the flight controller tracks) integrated over `dt`, with no collisions.

## Rewards
The built-in world's terms: `progress_reward` per metre flown along +x, `-collision_penalty` on
a collision or on leaving the corridor, `+goal_bonus` on reaching `goal_distance`,
`-jerk_penalty * ||a_t - a_{t-1}||^2`, and `-clearance_penalty * max(0, 1 - clearance /
clearance_distance)` with the clearance to the nearest obstacle (`sim.world.clearance`, the
same field).

## Episode end
`terminated` on a collision, on leaving the corridor (|y| > `corridor_half_width` -
`drone_radius`) or on reaching the goal; `truncated` after `max_steps`. A collision is what
PyBullet reports: a contact of the drone with any other body during the control period, or a
gap under `drone_radius` between the drone's collision shape and an obstacle, a wall, the floor
or the ceiling at its end (`getClosestPoints`), so the drone is as wide as the built-in one.
`info` holds `is_success`, `collision`, `out_of_corridor`, `distance` (x) and `clearance`.

## Determinism
The seed gives the obstacle field and then the motor noise's generator, and PyBullet steps
deterministically, so the same seed and commands give the same episode.

## Options
Every field of `ciphernav.config.SimConfig` is an environment option (`difficulty`, speeds,
`dt`, geometry, reward terms); an unknown option is an error. `dt` must be a whole number of
controller ticks (1/120 s).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import math
from typing import Any

import gymnasium as gym
import numpy as np

from ciphernav.config import SimConfig, from_dict, to_dict
from ciphernav.sim.evaluation import EnvFactory
from ciphernav.sim.frames import FrameStack, depth_to_uint8
from ciphernav.sim.render import render_view
from ciphernav.sim.rules import step_reward, validated_action
from ciphernav.sim.world import COLUMN, Obstacles, clearance, generate

INSTALL_HINT = ("pip install 'ciphernav[pyflyt]' && pip install --no-deps pyflyt==0.29.0 (its "
                "numpy<2 pin is left out: it runs on numpy 2; `make setup` does both)")
CONTROL_HZ = 120
VELOCITY_MODE = 6
NEAR = 0.05
WALL = 0.5  # thickness of the walls and the ceiling slab (m)
BEHIND = 5.0  # how far the walls reach behind the start (m)
CALIBRATION_SECONDS = 3.0
LIN_VEL, Z_VEL = 2, 0  # mode 6's velocity loops in QuadX.PIDs and QuadX.z_PIDs


@dataclasses.dataclass(frozen=True)
class Cruise:
    """The controller state of straight flight at the forward speed: pitch (rad) and the
    outputs of the horizontal and vertical velocity loops."""

    pitch: float
    outputs: tuple[np.ndarray, ...]


# Calibrated cruise states by (forward_speed, start_height, dt): the calibration is
# deterministic (a fresh aviary, seeded generator), so one per process serves every env.
_CRUISES: dict[tuple[float, float, float], Cruise] = {}


class PyFlytError(RuntimeError):
    """The PyFlyt world cannot be flown: PyFlyt or PyBullet is not installed."""


@functools.cache
def _simulator() -> tuple[Any, Any]:
    """PyBullet and PyFlyt's `Aviary`, imported only when the PyFlyt world is flown."""
    try:
        import pybullet  # noqa: PLC0415 - optional extra
        from PyFlyt.core import Aviary  # noqa: PLC0415 - optional extra
    except ImportError as exc:
        raise PyFlytError(f"the PyFlyt world needs PyFlyt and PyBullet: {INSTALL_HINT} "
                          f"({exc})") from exc
    return pybullet, Aviary


def available() -> None:
    """Raise `PyFlytError` (naming the extra to install) unless PyFlyt can be imported."""
    _simulator()


def planar_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL depth-buffer values in [0, 1] -> distance along the optical axis (m)."""
    return far * near / (far - (far - near) * zbuffer)


def body_z_axis(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """The body's z axis in the ground frame: the third column of R = Rz(yaw) Ry(pitch)
    Rx(roll), PyBullet's Euler convention."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr])


class PyFlytNavEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, config: SimConfig | None = None, render_mode: str | None = None, **options: Any
    ) -> None:
        self.cfg = from_dict(SimConfig, {**to_dict(config or SimConfig()), **options})
        ticks = self.cfg.dt * CONTROL_HZ
        if abs(ticks - round(ticks)) > 1e-9:
            raise ValueError(f"dt must be a multiple of 1/{CONTROL_HZ} s (the flight controller's "
                             f"tick), got {self.cfg.dt}")
        self._ticks = int(round(ticks))
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}: only 'rgb_array' is supported")
        self.render_mode = render_mode
        s = self.cfg.frame_size
        self.observation_space = gym.spaces.Box(0, 255, (1, s, s * self.cfg.stack), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.stack = FrameStack(self.cfg.stack, s, s)
        self.p, aviary = _simulator()
        start = np.array([[0.0, 0.0, self.cfg.start_height]])
        with contextlib.redirect_stdout(io.StringIO()):  # Aviary prints terminal escapes
            self.aviary = aviary(start_pos=start, start_orn=np.zeros((1, 3)),
                                 drone_type="quadx", drone_options={"control_hz": CONTROL_HZ},
                                 render=False, np_random=np.random.default_rng(0))
        far = 2.0 * self.cfg.max_depth
        self._projection = self.aviary.computeProjectionMatrixFOV(
            fov=self.cfg.camera_fov_deg, aspect=1.0, nearVal=NEAR, farVal=far)
        self._far = far
        key = (self.cfg.forward_speed, self.cfg.start_height, self.cfg.dt)
        if key not in _CRUISES:
            _CRUISES[key] = self._calibrate_cruise()
        self._cruise = _CRUISES[key]
        self.obstacles: Obstacles | None = None
        self._bodies: list[int] = []
        self._obs: np.ndarray | None = None
        self._depth: np.ndarray | None = None
        self.pos: np.ndarray = np.zeros(3)
        self.trail: list[np.ndarray] = []
        self.last_action = np.zeros(2)
        self.steps = 0

    @property
    def _drone(self) -> Any:
        return self.aviary.drones[0]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise ValueError("PyFlytNav-v0 takes its options when it is made, not at reset")
        self.obstacles = generate(self.cfg, self.np_random)
        self.aviary.np_random = np.random.default_rng(int(self.np_random.integers(2**63)))
        self.aviary.reset()
        self._bodies = self._build_scene(self.obstacles)
        self.aviary.register_all_new_bodies()
        self._start_cruising(self._cruise)
        self.pos = np.array(self._drone.state[3], dtype=np.float64)
        self.trail = [self.pos.copy()]
        self.last_action = np.zeros(2)
        self.steps = 0
        self._obs = self.stack.reset(self._frame())
        clear = clearance(self.obstacles, self.pos, self.cfg.clearance_distance)
        return self._obs, self._info(False, False, False, clear)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._obs is None or self.obstacles is None:
            raise RuntimeError("call reset() before step()")
        a = validated_action(action)
        cfg = self.cfg
        wanted = np.array([cfg.forward_speed, a[0] * cfg.max_lateral_speed,
                           a[1] * cfg.max_vertical_speed])
        touched = self._fly(wanted)
        x_before = self.pos[0]
        self.pos = np.array(self._drone.state[3], dtype=np.float64)
        self.trail.append(self.pos.copy())
        self.steps += 1

        clear = clearance(self.obstacles, self.pos, cfg.clearance_distance)
        collision = bool(touched or self._near_any(cfg.drone_radius))
        out = bool(abs(self.pos[1]) > cfg.corridor_half_width - cfg.drone_radius)
        success = bool(self.pos[0] >= cfg.goal_distance and not (collision or out))
        reward = step_reward(cfg, float(self.pos[0] - x_before), a, self.last_action,
                             collision or out, success)
        reward -= cfg.clearance_penalty * max(0.0, 1.0 - clear / cfg.clearance_distance)
        self.last_action = a
        terminated = bool(collision or out or success)
        truncated = bool(self.steps >= cfg.max_steps and not terminated)
        self._obs = self.stack.push(self._frame())
        return self._obs, float(reward), terminated, truncated, self._info(success, collision,
                                                                           out, clear)

    def predict_path(self, commands: np.ndarray) -> np.ndarray:
        """Positions (n, 3) the drone would pass flying `commands` (n, 2) from now if it
        tracked each commanded velocity exactly (what the flight controller aims at), with no
        collisions: what a plan predicts."""
        cfg, pos, path = self.cfg, self.pos.copy(), []
        for a in np.asarray(commands, np.float64).reshape(-1, 2):
            a = np.clip(a, -1.0, 1.0)
            pos = pos + cfg.dt * np.array([cfg.forward_speed, a[0] * cfg.max_lateral_speed,
                                           a[1] * cfg.max_vertical_speed])
            path.append(pos)
        return np.array(path).reshape(-1, 3)

    def render(self, plan_path: np.ndarray | None = None) -> np.ndarray | None:
        """The built-in world's view: the current depth frame (coloured) beside the top-down
        map of the obstacle field, the drone's trail and `plan_path` if given."""
        if self.render_mode != "rgb_array" or self.obstacles is None or self._depth is None:
            return None
        return render_view(self.cfg, self.obstacles, self._depth, np.array(self.trail),
                           plan_path)

    def close(self) -> None:
        """Disconnect the PyBullet client (once)."""
        if self.aviary is not None and self.aviary.isConnected():
            self.aviary.disconnect()

    def _calibrate_cruise(self) -> Cruise:
        """Fly the freshly made aviary straight ahead for `CALIBRATION_SECONDS` and keep what
        cruising at `forward_speed` needs: the pitch, and the outputs (integral plus
        proportional term) of the horizontal and vertical velocity loops, so that an episode
        starts in cruise instead of sinking while the integrators wind up."""
        self._start_cruising(Cruise(0.0, ()))
        forward = np.array([self.cfg.forward_speed, 0.0, 0.0])
        for _ in range(int(round(CALIBRATION_SECONDS / self.cfg.dt))):
            self._fly(forward)
        loops = self._velocity_loops()
        return Cruise(float(self._drone.state[1][1]),
                      tuple(pid._integral + pid.kp * pid._prev_error for pid in loops))

    def _velocity_loops(self) -> tuple[Any, Any]:
        """Mode 6's horizontal velocity PID and its vertical velocity PID."""
        drone = self._drone
        return drone.PIDs[LIN_VEL], drone.z_PIDs[Z_VEL]

    def _start_cruising(self, cruise: Cruise) -> None:
        """Velocity mode, the drone at the start pose flying forward at `forward_speed` with
        its velocity loops set to `cruise`, and its body invisible to its own camera."""
        av, drone, cfg = self.aviary, self._drone, self.cfg
        av.set_mode(VELOCITY_MODE)
        av.resetBasePositionAndOrientation(drone.Id, [0.0, 0.0, cfg.start_height],
                                           av.getQuaternionFromEuler([0.0, cruise.pitch, 0.0]))
        av.resetBaseVelocity(drone.Id, [cfg.forward_speed, 0.0, 0.0], [0.0, 0.0, 0.0])
        for pid, output in zip(self._velocity_loops(), cruise.outputs):
            pid._integral = output.copy()
        for link in range(-1, av.getNumJoints(drone.Id)):
            av.changeVisualShape(drone.Id, link, rgbaColor=[0.0, 0.0, 0.0, 0.0])
        drone.update_state()

    def _fly(self, wanted: np.ndarray) -> bool:
        """One control period of controller ticks towards the ground velocity `wanted`; True
        when PyBullet reported a contact of the drone in it."""
        drone, touched = self._drone, False
        for _ in range(self._ticks):
            vertical = float(body_z_axis(*drone.state[1]) @ wanted)
            self.aviary.set_setpoint(0, np.array([wanted[0], wanted[1], 0.0, vertical]))
            self.aviary.step()
            touched = touched or bool(self.aviary.contact_array[drone.Id].any())
        return touched

    def _near_any(self, gap: float) -> bool:
        """Whether any static body lies within `gap` of the drone's collision shape."""
        drone = self._drone.Id
        return any(self.aviary.getClosestPoints(drone, body, gap) for body in self._bodies)

    def _build_scene(self, obs: Obstacles) -> list[int]:
        """The obstacles, walls and ceiling as static PyBullet bodies, plus the floor plane."""
        cfg, bodies = self.cfg, [int(self.aviary.planeId)]
        length = cfg.goal_distance + cfg.max_depth + BEHIND
        mid_x = length / 2.0 - BEHIND
        w, h = cfg.corridor_half_width, cfg.ceiling
        for y in (w + WALL / 2.0, -w - WALL / 2.0):
            bodies.append(self._box((mid_x, y, h / 2.0), (length / 2.0, WALL / 2.0, h / 2.0)))
        bodies.append(self._box((mid_x, 0.0, h + WALL / 2.0),
                                (length / 2.0, w + WALL, WALL / 2.0)))
        for i in range(len(obs)):
            z0, z1 = float(obs.z0[i]), float(obs.z1[i])
            centre = (float(obs.cx[i]), float(obs.cy[i]), (z0 + z1) / 2.0)
            if obs.kind[i] == COLUMN:
                bodies.append(self._cylinder(centre, float(obs.rx[i]), z1 - z0))
            else:
                bodies.append(self._box(centre, (float(obs.rx[i]), float(obs.ry[i]),
                                                 (z1 - z0) / 2.0)))
        return bodies

    def _box(self, centre: tuple[float, float, float],
             half: tuple[float, float, float]) -> int:
        shape = self.aviary.createCollisionShape(self.p.GEOM_BOX, halfExtents=half)
        return int(self.aviary.createMultiBody(0.0, shape, -1, centre))

    def _cylinder(self, centre: tuple[float, float, float], radius: float,
                  height: float) -> int:
        shape = self.aviary.createCollisionShape(self.p.GEOM_CYLINDER, radius=radius,
                                                 height=height)
        return int(self.aviary.createMultiBody(0.0, shape, -1, centre))

    def _frame(self) -> np.ndarray:
        """The gimballed camera's depth image as one uint8 frame of the stack."""
        s, yaw = self.cfg.frame_size, float(self._drone.state[1][2])
        eye = self.pos
        target = eye + np.array([math.cos(yaw), math.sin(yaw), 0.0])
        view = self.aviary.computeViewMatrix(eye.tolist(), target.tolist(), [0.0, 0.0, 1.0])
        _, _, _, zbuffer, _ = self.aviary.getCameraImage(
            s, s, viewMatrix=view, projectionMatrix=self._projection,
            renderer=self.p.ER_TINY_RENDERER, flags=self.p.ER_NO_SEGMENTATION_MASK,
            shadow=0)
        z = np.asarray(zbuffer, np.float64).reshape(s, s)
        depth = np.minimum(planar_depth(z, NEAR, self._far), self.cfg.max_depth)
        self._depth = depth
        return depth_to_uint8(depth, self.cfg.max_depth)

    def _info(self, success: bool, collision: bool, out: bool, clear: float) -> dict[str, Any]:
        return {
            "is_success": bool(success),
            "collision": bool(collision),
            "out_of_corridor": bool(out),
            "distance": float(self.pos[0]),
            "clearance": float(clear),
        }


def pyflyt_factory() -> EnvFactory:
    """The PyFlyt world; `PyFlytError` naming the extra when PyFlyt is not installed."""
    available()
    return EnvFactory("pyflyt", PyFlytNavEnv)
