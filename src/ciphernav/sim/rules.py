"""What every world shares: the action it accepts and the reward terms of a step."""

from __future__ import annotations

import numpy as np

from ciphernav.config import SimConfig


def validated_action(action: np.ndarray) -> np.ndarray:
    """The command as float64 of shape (2,), clipped to [-1, 1]; bad input is refused."""
    a = np.asarray(action, dtype=np.float64)
    if a.shape != (2,):
        raise ValueError(f"action must have shape (2,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"action must be finite, got {a.tolist()}")
    return np.clip(a, -1.0, 1.0)


def step_reward(cfg: SimConfig, progress: float, action: np.ndarray, last_action: np.ndarray,
                crashed: bool, success: bool) -> float:
    """progress_reward * metres flown - jerk_penalty * ||a_t - a_{t-1}||^2, minus the collision
    penalty on a crash, plus the goal bonus on success."""
    reward = cfg.progress_reward * progress
    reward -= cfg.jerk_penalty * float(np.sum((action - last_action) ** 2))
    if crashed:
        reward -= cfg.collision_penalty
    if success:
        reward += cfg.goal_bonus
    return float(reward)
