"""The delayed world as a decision process: one step is one decision of a drone that waits.

`DelayedPlanEnv` wraps a world with the built-in world's spaces (ObstacleNav-v0, AirSim) so that
a learner (PPO) trains on exactly the flight that `sim.latency` defines and
`sim.evaluation.evaluate_policy` flies with a fixed latency and one decision in flight.

## Spaces
- Observation: the wrapped world's, (1, 50, 150) uint8: the camera's last frames at the step
  the decision is asked.
- Action: `Box(-1, 1, (2 P,))`: a plan of P commands (lateral, vertical), counted from the
  step of the observation (`sim.latency`). P = 1 is the hold-last-command baseline.

## Dynamics
`reset` returns the observation of decision 0, asked at step 0 (the drone hovers until its
answer arrives). `step(plan)` records the answer to the last observation, arriving `latency`
seconds later (`sim.latency.Drone`, one decision in flight), then flies the wrapped world one
control step at a time (the plan in force, caught up with when `catch_up` is set as the
world's `EnvFactory.catch_up` says, or the held command) until the answer is applied
and the drone asks its next decision, or the episode ends. With latency L and control period
dt the drone decides every L seconds (the next observation goes out the moment an answer
arrives, `sim.latency`), so a decision flies `floor(L / dt)` or `ceil(L / dt)` control steps
(at least 1).

## Reward, termination
The reward of a decision is the sum of the wrapped world's rewards over its control steps.
Termination and truncation are the wrapped world's; `info` is that of the last control step,
plus `steps` (control steps this decision flew) and, at the episode's end, `flight`: the
drone's counters (`Drone.figures`).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ciphernav.sim.latency import COMMAND_SIZE, Drone, Latency


class DelayedPlanEnv(gym.Wrapper):
    """A world flown one latency-delayed plan at a time (see the module docstring)."""

    def __init__(self, env: gym.Env, plan: int, latency: float, dt: float,
                 catch_up: bool = False) -> None:
        super().__init__(env)
        if plan < 1:
            raise ValueError(f"a plan has at least one command, got plan={plan}")
        self.latency = Latency(latency).of(None)  # refuses a negative or non-finite latency
        self.dt, self.plan, self.catch_up = float(dt), int(plan), bool(catch_up)
        self.action_space = spaces.Box(-1.0, 1.0, (COMMAND_SIZE * self.plan,), np.float32)
        self.drone = Drone(self.dt, catch_up=self.catch_up)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.drone = Drone(self.dt, catch_up=self.catch_up)
        self.drone.deliver()
        return obs, info

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        self.drone.ask(np.asarray(action, np.float64), self.latency)
        total, steps = 0.0, 0
        while True:
            obs, reward, term, trunc, info = self.env.step(self.drone.command().value)
            self.drone.advance()
            total, steps = total + float(reward), steps + 1
            if term or trunc:
                return obs, total, term, trunc, {**info, "steps": steps,
                                                    "flight": self.drone.figures()}
            self.drone.deliver()
            if self.drone.wants_decision:
                return obs, total, False, False, {**info, "steps": steps}
