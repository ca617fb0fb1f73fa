"""Closed-loop evaluation on seeds reserved for it, never used in training.

A policy here is any function from a batch of observations (B, 1, 50, 150) uint8 to plans
(B, 2 P): P commands, P = 1 for a policy that answers with one action. The episodes run side by
side so that a network is called once per step for all the drones that ask a decision then
(every drone at every step in lockstep flight; see `sim.latency` for flight under latency).
The world they fly is an `EnvFactory`: the built-in one by default; a simulator with a single
vehicle (AirSim) flies its episodes one after another.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import gymnasium as gym
import numpy as np

from ciphernav.config import SimConfig
from ciphernav.sim.latency import Drone, Latency, LatencyError, as_plan
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

BatchPolicy = Callable[[np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class EnvFactory:
    """How a command makes the world it flies: `make(config)` -> an environment with the built-in
    world's spaces and info keys. `max_envs` is how many may be alive at once (None: any number;
    1 for a simulator that flies one vehicle, where a second environment would steer the same
    drone). `copyable`: `copy.deepcopy` of one of its environments is an independent world in
    the same state (a pure-Python world; not one whose state lives in a simulator).
    `catch_up`: whether drones there catch up with late plans unless told otherwise
    (`sim.latency`): for a drone whose velocity follows its command, as in the built-in world.
    In PyFlyt it loses (the fast plan student at 0.5 s over 50 worlds: 0.58 against 0.74)."""

    name: str
    make: Callable[..., gym.Env]
    max_envs: int | None = None
    copyable: bool = False
    catch_up: bool = False

    def catches_up(self, choice: bool | None) -> bool:
        """`choice` where given, else this world's `catch_up`."""
        return self.catch_up if choice is None else choice


BUILTIN = EnvFactory("builtin", ObstacleNavEnv, copyable=True, catch_up=True)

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


@dataclasses.dataclass
class _Tally:
    """What evaluation adds up over its episodes."""

    returns: np.ndarray
    steps: np.ndarray
    success: np.ndarray
    collision: np.ndarray
    counts: dict[str, int]

    @classmethod
    def of(cls, episodes: int) -> _Tally:
        return cls(np.zeros(episodes), np.zeros(episodes, int), np.zeros(episodes, bool),
                   np.zeros(episodes, bool), dict.fromkeys(_COUNTS, 0))

    def end(self, e: int, info: dict, drone: Drone) -> None:
        self.success[e] = info["is_success"]
        self.collision[e] = info["collision"] or info["out_of_corridor"]
        figures = drone.figures()
        for k in self.counts:
            self.counts[k] += figures[k]

    def summary(self, latency: Latency, in_flight: int, catch_up: bool
                ) -> dict[str, float | int]:
        return {
            "episodes": int(self.returns.size),
            "success_rate": float(self.success.mean()),
            "collision_rate": float(self.collision.mean()),
            "mean_return": float(self.returns.mean()),
            "mean_steps": float(self.steps.mean()),
            "latency_seconds": float(latency.of(None)),
            "in_flight": int(in_flight),
            "catch_up": bool(catch_up),
            **self.counts,
        }


_COUNTS = ("decisions", "dropped_plans", "late_plans", "held_steps")


def _ask(policy: BatchPolicy, obs: np.ndarray, drones: list[Drone], idx: np.ndarray,
         latency: Latency) -> None:
    """One policy call for every drone in `idx` that asks a decision at this step."""
    for i in idx:
        drones[i].deliver()
    ask = [i for i in idx if drones[i].wants_decision]
    if not ask:
        return
    plans = np.asarray(policy(obs[ask]), dtype=np.float32)
    if plans.ndim != 2 or plans.shape[0] != len(ask) or plans.shape[1] % 2:
        raise ValueError(f"policy returned shape {plans.shape}, expected ({len(ask)}, 2 P)")
    for i, values in zip(ask, plans):
        drones[i].ask(values, latency.of(None))


def _fly_wave(policy: BatchPolicy, envs: list[gym.Env], episode: np.ndarray, seeds: list[int],
              drones: list[Drone], latency: Latency, tally: _Tally,
              on_episode: Callable[[int], None] | None) -> None:
    """Fly episodes `episode` side by side, env i on world `seeds[i]`, until all have ended."""
    obs = np.stack([envs[i].reset(seed=seeds[i])[0] for i in range(episode.size)])
    alive = np.ones(episode.size, bool)
    while alive.any():
        idx = np.flatnonzero(alive)
        _ask(policy, obs, drones, idx, latency)
        for i in idx:
            e = int(episode[i])
            obs[i], r, term, trunc, info = envs[i].step(drones[i].command().value)
            drones[i].advance()
            tally.returns[e] += r
            tally.steps[e] += 1
            if term or trunc:
                alive[i] = False
                tally.end(e, info, drones[i])
                if on_episode is not None:
                    on_episode(e)


def evaluate_policy(
    policy: BatchPolicy,
    episodes: int = 100,
    seed: int = 0,
    config: SimConfig | None = None,
    on_episode: Callable[[int], None] | None = None,
    world: EnvFactory = BUILTIN,
    latency: Latency | None = None,
    in_flight: int = 1,
    first_episode: int = 0,
    catch_up: bool | None = None,
) -> dict[str, float | int]:
    """Fly `episodes` evaluation worlds; success, collision rate, mean return and steps.

    The policy answers each observation with a plan (B, 2 P): P commands; P = 1 for a policy
    that makes no plans. With `latency` (fixed seconds; default 0, lockstep) the world keeps
    moving while a decision is computed, as `sim.latency` states: the drone flies its plan in
    force (catching up with a plan that arrives late where `world.catches_up(catch_up)`) and
    holds the last command past its end. The episodes fly in waves of at most
    `world.max_envs` (all at once in the built-in world), one policy call per step for every
    drone that asks a decision at that step. The worlds are evaluation episodes
    `first_episode .. first_episode + episodes - 1` of evaluation seed `seed`.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    latency = latency or Latency(0.0)
    catch_up = world.catches_up(catch_up)
    if latency.measured:
        raise LatencyError("plaintext evaluation has no measured latency: give seconds")
    cfg = config or SimConfig()
    wave = episodes if world.max_envs is None else min(episodes, world.max_envs)
    tally = _Tally.of(episodes)
    envs = [world.make(config) for _ in range(wave)]
    try:
        for first in range(0, episodes, wave):
            episode = np.arange(first, min(first + wave, episodes))
            seeds = [evaluation_seed(seed, first_episode + int(e)) for e in episode]
            drones = [Drone(cfg.dt, in_flight, catch_up=catch_up) for _ in episode]
            _fly_wave(policy, envs, episode, seeds, drones, latency, tally, on_episode)
    finally:
        for env in envs:
            env.close()
    return tally.summary(latency, in_flight, catch_up)


def record_frames(
    policy: BatchPolicy,
    seeds: list[int],
    every: int = 1,
    config: SimConfig | None = None,
    world: EnvFactory = BUILTIN,
) -> np.ndarray:
    """Observations (N, 1, 50, 150) uint8 that `policy` sees flying the worlds `seeds` of
    `world` in lockstep (a plan's first command), keeping one step in `every`."""
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    if world.max_envs is not None and len(seeds) > world.max_envs:
        raise ValueError(f"the {world.name} world flies at most {world.max_envs} env(s) at "
                         f"once, {len(seeds)} worlds were asked for")
    envs = [world.make(config) for _ in seeds]
    obs = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, seeds)])
    alive = np.ones(len(seeds), bool)
    frames, step = [], 0
    while alive.any():
        idx = np.flatnonzero(alive)
        if step % every == 0:
            frames.append(obs[idx].copy())
        plans = np.asarray(policy(obs[idx]), dtype=np.float32)
        for k, e in enumerate(idx):
            o, _, term, trunc, _ = envs[e].step(as_plan(plans[k])[0])  # lockstep: a plan's first
            obs[e] = o
            alive[e] = not (term or trunc)
        step += 1
    return np.concatenate(frames)
