"""Closed-loop evaluation on seeds reserved for it, never used in training.

A policy here is any function from a batch of observations (B, 1, 50, 150) uint8 to actions
(B, 2); the episodes run in lockstep so that a network is called once per step for all of them.
The world they fly is an `EnvFactory`: the built-in one by default; a simulator with a single
vehicle (AirSim) flies its episodes one after another.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from ciphernav.config import SimConfig
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

BatchPolicy = Callable[[np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class EnvFactory:
    """How a command makes the world it flies: `make(config)` -> an environment with the built-in
    world's spaces and info keys. `max_envs` is how many may be alive at once (None: any number;
    1 for a simulator that flies one vehicle, where a second environment would steer the same
    drone)."""

    name: str
    make: Callable[..., gym.Env]
    max_envs: int | None = None


BUILTIN = EnvFactory("builtin", ObstacleNavEnv)

# Training seeds stay below this; evaluation seed S, episode e flies EVAL_SEED_BASE + 1000 S + e.
EVAL_SEED_BASE = 1_000_000_000
MAX_EVAL_EPISODES = 1000


def evaluation_seed(seed: int, episode: int) -> int:
    """The world seed of evaluation episode `episode` under evaluation seed `seed`."""
    if not 0 <= episode < MAX_EVAL_EPISODES:
        raise ValueError(f"episode index must be in [0, {MAX_EVAL_EPISODES}), got {episode}")
    if seed < 0:
        raise ValueError(f"evaluation seed must be >= 0, got {seed}")
    return EVAL_SEED_BASE + MAX_EVAL_EPISODES * seed + episode


def straight_policy(obs: np.ndarray) -> np.ndarray:
    """The baseline that never steers."""
    return np.zeros((obs.shape[0], 2), np.float32)


def evaluate_policy(
    policy: BatchPolicy,
    episodes: int = 100,
    seed: int = 0,
    config: SimConfig | None = None,
    on_episode: Callable[[int], None] | None = None,
    world: EnvFactory = BUILTIN,
) -> dict[str, float | int]:
    """Fly `episodes` evaluation worlds; success, collision rate, mean return and steps.

    The episodes fly in waves of at most `world.max_envs` (all at once in the built-in world).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    wave = episodes if world.max_envs is None else min(episodes, world.max_envs)
    returns = np.zeros(episodes)
    steps = np.zeros(episodes, int)
    success = np.zeros(episodes, bool)
    collision = np.zeros(episodes, bool)
    envs = [world.make(config) for _ in range(wave)]
    try:
        for first in range(0, episodes, wave):
            episode = np.arange(first, min(first + wave, episodes))
            obs = np.stack([envs[i].reset(seed=evaluation_seed(seed, int(e)))[0]
                            for i, e in enumerate(episode)])
            alive = np.ones(episode.size, bool)
            while alive.any():
                idx = np.flatnonzero(alive)
                actions = np.asarray(policy(obs[idx]), dtype=np.float32)
                if actions.shape != (idx.size, 2):
                    raise ValueError(
                        f"policy returned shape {actions.shape}, expected {(idx.size, 2)}")
                for a, i in zip(actions, idx):
                    e = episode[i]
                    o, r, term, trunc, info = envs[i].step(a)
                    obs[i] = o
                    returns[e] += r
                    steps[e] += 1
                    if term or trunc:
                        alive[i] = False
                        success[e] = info["is_success"]
                        collision[e] = info["collision"] or info["out_of_corridor"]
                        if on_episode is not None:
                            on_episode(int(e))
    finally:
        for env in envs:
            env.close()
    return {
        "episodes": int(episodes),
        "success_rate": float(success.mean()),
        "collision_rate": float(collision.mean()),
        "mean_return": float(returns.mean()),
        "mean_steps": float(steps.mean()),
    }


def record_frames(
    policy: BatchPolicy,
    seeds: list[int],
    every: int = 1,
    config: SimConfig | None = None,
) -> np.ndarray:
    """Observations (N, 1, 50, 150) uint8 that `policy` sees flying the worlds `seeds`,
    keeping one step in `every`."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    envs = [ObstacleNavEnv(config) for _ in seeds]
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds)])
    alive = np.ones(len(seeds), bool)
    frames, step = [], 0
    while alive.any():
        idx = np.flatnonzero(alive)
        if step % every == 0:
            frames.append(obs[idx].copy())
        actions = np.asarray(policy(obs[idx]), dtype=np.float32)
        for a, e in zip(actions, idx):
            o, _, term, trunc, _ = envs[e].step(a)
            obs[e] = o
            alive[e] = not (term or trunc)
        step += 1
    return np.concatenate(frames)
