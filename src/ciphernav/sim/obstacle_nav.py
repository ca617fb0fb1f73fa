"""`ciphernav/ObstacleNav-v0`: a drone flies a corridor of obstacles, seen by a depth camera.

## Description
The drone flies forward (+x) at a constant speed through a corridor with a floor, a ceiling and
walls, past columns (floor to ceiling) and boxes (standing on the floor or hanging from the
ceiling) placed at random from the seed. It steers with lateral and vertical velocity commands and
must reach the goal distance without touching anything.

## Action space
`Box(-1, 1, (2,), float32)`:

| index | command | scaled to |
|---|---|---|
| 0 | lateral velocity (+ = left) | `max_lateral_speed` m/s |
| 1 | vertical velocity (+ = up) | `max_vertical_speed` m/s |

Velocities follow the command with a first-order response (time constant
`velocity_time_constant`), integrated with a fixed step `dt`.

## Observation space
`Box(0, 255, (1, 50, 150), uint8)`: the last 3 depth frames (50x50, 90 degree field of view,
planar depth clipped at `max_depth` and scaled so 0 is at the camera and 255 is far) side by
side, oldest on the left. At reset the stack holds the first frame three times.

## Rewards
| term | value |
|---|---|
| forward progress | `progress_reward` per metre flown |
| collision or leaving the corridor | `-collision_penalty`, episode ends |
| reaching `goal_distance` | `+goal_bonus`, episode ends |
| jerky commands | `-jerk_penalty * ||a_t - a_{t-1}||^2` |
| flying close to an obstacle | `-clearance_penalty * max(0, 1 - clearance / clearance_distance)` |

## Episode end
`terminated` on a collision (obstacle, floor or ceiling), on leaving the corridor or on reaching
the goal; `truncated` after `max_steps`. `info` holds `is_success`, `collision`,
`out_of_corridor`, `distance` and `clearance`.

## Options
Every field of `ciphernav.config.SimConfig` is an environment option (for example
`difficulty="easy" | "medium" | "hard"`); an unknown option is an error.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from ciphernav.config import SimConfig, from_dict, to_dict
from ciphernav.sim.frames import FrameStack, depth_to_uint8
from ciphernav.sim.render import render_view
from ciphernav.sim.rules import step_reward, validated_action
from ciphernav.sim.world import DepthCamera, Obstacles, clearance, generate


class ObstacleNavEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, config: SimConfig | None = None, render_mode: str | None = None, **options: Any
    ) -> None:
        base = to_dict(config or SimConfig())
        self.cfg = from_dict(SimConfig, {**base, **options})
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}: only 'rgb_array' is supported")
        self.render_mode = render_mode
        s = self.cfg.frame_size
        self.observation_space = gym.spaces.Box(0, 255, (1, s, s * self.cfg.stack), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.camera = DepthCamera(self.cfg)
        self.stack = FrameStack(self.cfg.stack, s, s)
        self.obstacles: Obstacles | None = None
        self.pos: np.ndarray = np.zeros(3)
        self.vel = np.zeros(2)
        self.last_action = np.zeros(2)
        self.steps = 0
        self.trail: list[np.ndarray] = []
        self._depth = np.zeros((s, s), np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            self.cfg = from_dict(SimConfig, {**to_dict(self.cfg), **options})
            self.camera = DepthCamera(self.cfg)
        self.obstacles = generate(self.cfg, self.np_random)
        self.pos = np.array([0.0, 0.0, self.cfg.start_height])
        self.vel = np.zeros(2)
        self.last_action = np.zeros(2)
        self.steps = 0
        self.trail = [self.pos.copy()]
        obs = self.stack.reset(self._frame())
        clear = clearance(self.obstacles, self.pos, self.cfg.clearance_distance)
        return obs, self._info(False, False, False, clear)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self.obstacles is None:
            raise RuntimeError("call reset() before step()")
        a = validated_action(action)
        cfg = self.cfg
        self.pos, self.vel = self._move(self.pos, self.vel, a)
        self.steps += 1
        self.trail.append(self.pos.copy())

        clear = clearance(self.obstacles, self.pos, cfg.clearance_distance)
        r = cfg.drone_radius
        collision = clear < r or self.pos[2] < r or self.pos[2] > cfg.ceiling - r
        out = abs(self.pos[1]) > cfg.corridor_half_width - r
        success = bool(self.pos[0] >= cfg.goal_distance and not (collision or out))

        reward = step_reward(cfg, cfg.forward_speed * cfg.dt, a, self.last_action,
                             bool(collision or out), success)
        reward -= cfg.clearance_penalty * max(0.0, 1.0 - clear / cfg.clearance_distance)
        self.last_action = a
        terminated = bool(collision or out or success)
        truncated = bool(self.steps >= cfg.max_steps and not terminated)
        obs = self.stack.push(self._frame())
        return obs, float(reward), terminated, truncated, self._info(success, collision, out, clear)

    def predict_path(self, commands: np.ndarray) -> np.ndarray:
        """Positions (n, 3) the drone would pass flying `commands` (n, 2) from now, with the
        world's own dynamics and no collisions: what a plan predicts."""
        pos, vel, path = self.pos.copy(), self.vel.copy(), []
        for a in np.asarray(commands, np.float64).reshape(-1, 2):
            pos, vel = self._move(pos, vel, np.clip(a, -1.0, 1.0))
            path.append(pos)
        return np.array(path).reshape(-1, 3)

    def _move(self, pos: np.ndarray, vel: np.ndarray, a: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
        """One control period: velocities follow the command (first order), then integrate."""
        cfg = self.cfg
        vel = velocity_response(cfg, vel, a)
        return pos + cfg.dt * np.array([cfg.forward_speed, vel[0], vel[1]]), vel

    def render(self, plan_path: np.ndarray | None = None) -> np.ndarray | None:
        if self.render_mode != "rgb_array" or self.obstacles is None:
            return None
        return render_view(self.cfg, self.obstacles, self._depth, np.array(self.trail),
                           plan_path)

    def _frame(self) -> np.ndarray:
        assert self.obstacles is not None
        self._depth = self.camera.depth(self.obstacles, self.pos)
        return depth_to_uint8(self._depth, self.cfg.max_depth)

    def _info(self, success: bool, collision: bool, out: bool, clear: float) -> dict[str, Any]:
        return {
            "is_success": bool(success),
            "collision": bool(collision),
            "out_of_corridor": bool(out),
            "distance": float(self.pos[0]),
            "clearance": float(clear),
        }


def velocity_response(cfg: SimConfig, vel: np.ndarray, a: np.ndarray) -> np.ndarray:
    """Lateral and vertical velocity (..., 2) one control period after commands `a` (..., 2):
    first order towards the commanded speeds (time constant `velocity_time_constant`)."""
    cmd = a * np.array([cfg.max_lateral_speed, cfg.max_vertical_speed])
    return vel + (cmd - vel) * min(1.0, cfg.dt / cfg.velocity_time_constant)
