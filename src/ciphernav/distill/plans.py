"""Plan labels, and data from drones flying under latency (DAgger).

A *plan label* for a state is what the teacher would do from there: its closed-loop commands
over the next `horizon` control steps, flown on a copy of the world (`teacher_plans`). The
world is static and deterministic, so a drone that flies a perfect plan open loop from the
state's time passes exactly where the teacher would have flown; a plan answering a frame that is
L seconds old is flown from its step ceil(L / dt) on (`sim.latency`). A copy that ends (goal,
collision) before the horizon holds its last command.

`collect_plans` flies a policy (the teacher, or a student: DAgger, Ross et al. 2011, "A
Reduction of Imitation Learning and Structured Prediction to No-Regret Online Learning") on
training worlds under a latency drawn per episode from `latencies`, with the same perturbations
as `distill.data.collect` (a noise level per episode, random bursts), and stores every
`every`-th observation with the teacher's labels there: its features, latent and plan. With
`from_arrival` a plan label is instead what the drone will fly anyway until an answer asked now
lands (`Drone.upcoming`: the rest of its plan in force, then held), followed by the teacher's
plan from where that leaves the drone (`arrival_states`): the commands that matter are those
flown after the answer lands, and they start from where the drone will be, not from where the
teacher would have flown it. The drones fly as `sim.latency.Drone` does, catching up with a
late plan unless `catch_up` is False (the queued commands then include the catch-up). The
plan lands in `Dataset.action` as (N, 2 horizon) values, command after command (its first two
are the teacher's action at the observation), with `meta["plan_steps"] = horizon`.

A world that cannot be copied (PyFlyt: PyBullet's state lives in the simulator) gets its plan
labels from the teacher's own flight instead (`collect_flight_plans`): the teacher flies in
lockstep and unperturbed, and each stored state is labelled with the commands the teacher then
flew over the next `horizon` steps. For a deterministic teacher that is what `teacher_plans`
computes on a copy, since the copy's flight would be the flight itself; so only the teacher
flies there (no DAgger, no latency, no perturbations).
"""

from __future__ import annotations

import copy
import itertools
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from rich.progress import Progress

from ciphernav.config import DistillConfig, SimConfig, to_dict
from ciphernav.distill.data import (
    DATA_VERSION,
    Dataset,
    Perturbation,
    collection_worlds,
    holdout_episodes,
    teacher_labels,
    training_world,
)
from ciphernav.models.student import ConvPolicyNet
from ciphernav.sim.evaluation import BUILTIN, BatchPolicy, EnvFactory
from ciphernav.sim.latency import Drone, Latency, arrival_step
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

#: Worlds whose plans are labelled together (one teacher call per rollout step for all).
LABEL_BATCH = 128


@torch.no_grad()
def _teacher_actions(teacher: ConvPolicyNet, obs: np.ndarray) -> np.ndarray:
    x = torch.as_tensor(obs).float() / 255.0
    return torch.clamp(teacher(x), -1.0, 1.0).numpy().astype(np.float64)


def teacher_plans(teacher: ConvPolicyNet, copies: Sequence[ObstacleNavEnv], obs: np.ndarray,
                  horizon: int) -> np.ndarray:
    """(n, horizon, 2): the teacher's commands flying each world in `copies` from its state
    (`obs[i]` is what `copies[i]`'s camera holds now). The copies are flown: pass copies
    (`copy.deepcopy`) of the worlds, not the worlds themselves."""
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    cur = np.array(obs, copy=True)
    plans = np.zeros((len(copies), horizon, 2))
    alive = np.ones(len(copies), bool)
    for t in range(horizon):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            plans[:, t] = plans[:, t - 1]
            continue
        acts = _teacher_actions(teacher, cur[idx])
        plans[~alive, t] = plans[~alive, t - 1]
        for a, i in zip(acts, idx.tolist()):
            plans[i, t] = a
            o, _, term, trunc, _ = copies[i].step(a)
            cur[i] = o
            alive[i] = not (term or trunc)
    return plans


def arrival_states(copies: Sequence[ObstacleNavEnv], obs: np.ndarray,
                   queued: Sequence[np.ndarray]) -> np.ndarray:
    """Fly each copy through its queued commands (where the drone is when an answer asked now
    lands); the observations there. A copy that ends on the way stays where it ended."""
    out = np.array(obs, copy=True)
    for i, (env, cmds) in enumerate(zip(copies, queued)):
        for a in cmds:
            o, _, term, trunc, _ = env.step(np.clip(a, -1.0, 1.0))
            out[i] = o
            if term or trunc:
                break
    return out


def teacher_as_plan_policy(teacher: ConvPolicyNet) -> BatchPolicy:
    """The teacher as a policy of one-command plans."""
    return lambda obs: _teacher_actions(teacher, obs).astype(np.float32)


def collect_plans(
    teacher: ConvPolicyNet, steps: int, horizon: int, cfg: DistillConfig | None = None,
    sim: SimConfig | None = None, flyer: BatchPolicy | None = None,
    latencies: Sequence[float] = (0.0,), every: int = 1, progress: bool = True,
    from_arrival: bool = False,
    catch_up: bool = True,
) -> Dataset:
    """Fly `flyer` (default: the teacher) until `steps` observations are stored; see the module
    docstring."""
    cfg = cfg or DistillConfig()
    sim = sim or SimConfig(difficulty=cfg.difficulty)
    if steps < 1 or every < 1:
        raise ValueError(f"steps and every must be >= 1, got {steps} and {every}")
    lat = [Latency(float(s)) for s in latencies]
    if not lat:
        raise ValueError("give at least one latency")
    flyer = flyer or teacher_as_plan_policy(teacher)
    rng = np.random.default_rng(cfg.collect_seed)
    n_envs = max(1, min(cfg.collect_envs, steps))
    envs = [ObstacleNavEnv(sim) for _ in range(n_envs)]
    obs = np.zeros((n_envs, 1, sim.frame_size, sim.frame_size * sim.stack), np.uint8)
    drones: list[Drone] = [Drone(sim.dt, catch_up=catch_up) for _ in range(n_envs)]
    latency = [lat[0]] * n_envs
    shake = Perturbation(cfg, rng, n_envs)
    ep_id = np.zeros(n_envs, np.int64)
    next_episode = 0

    def start(e: int) -> None:
        nonlocal next_episode
        obs[e] = envs[e].reset(seed=training_world(cfg, next_episode))[0]
        drones[e] = Drone(sim.dt, catch_up=catch_up)
        latency[e] = lat[int(rng.integers(len(lat)))]
        ep_id[e] = next_episode
        shake.start(e)
        next_episode += 1

    for e in range(n_envs):
        start(e)
    keep_obs: list[np.ndarray] = []
    keep_plan: list[np.ndarray] = []
    keep_ep: list[int] = []
    keep_pert: list[bool] = []
    waiting: list[ObstacleNavEnv] = []
    queue: list[np.ndarray] = []
    n = 0

    def label() -> None:
        start_at = sum(len(p) for p in keep_plan)
        here = np.stack(keep_obs[start_at:])
        if not from_arrival:
            keep_plan.append(teacher_plans(teacher, waiting, here, horizon))
        else:
            ahead = arrival_states(waiting, here, queue)
            plans = teacher_plans(teacher, waiting, ahead, horizon)
            keep_plan.append(np.stack([np.concatenate([q, p[:horizon - len(q)]])[:horizon]
                                       for q, p in zip(queue, plans)]))
        waiting.clear()
        queue.clear()

    with Progress(disable=not progress) as bar:
        task = bar.add_task("collect plans", total=steps)
        while n < steps:
            for d in drones:
                d.deliver()
            ask = [e for e in range(n_envs) if drones[e].wants_decision]
            if ask:
                answers: list[np.ndarray] = list(np.asarray(flyer(obs[ask]), np.float64))
                for e, values in zip(ask, answers):
                    drones[e].ask(np.clip(values, -1, 1), latency[e].of(None))
            for e in [e for e in range(n_envs) if drones[e].step % every == 0][:steps - n]:
                waiting.append(copy.deepcopy(envs[e]))
                if from_arrival:
                    steps_away = arrival_step(0, latency[e].of(None), sim.dt)
                    queue.append(drones[e].upcoming(min(steps_away, horizon)))
                keep_obs.append(obs[e].copy())
                keep_ep.append(int(ep_id[e]))
                keep_pert.append(shake.perturbed(e))
                n += 1
            if len(waiting) >= LABEL_BATCH or (n >= steps and waiting):
                label()
            for e in range(n_envs):
                a = shake.apply(e, drones[e].command().value)
                drones[e].advance()
                o, _, term, trunc, _ = envs[e].step(np.clip(a, -1, 1))
                obs[e] = o
                if term or trunc:
                    start(e)
            bar.update(task, completed=n)
    return _dataset(teacher, np.stack(keep_obs), np.concatenate(keep_plan),
                    np.array(keep_ep), np.array(keep_pert, bool), rng, cfg, sim,
                    {"plan_steps": int(horizon), "latencies": [float(s) for s in latencies],
                     "every": int(every), "labels_from": "arrival" if from_arrival
                     else "frame", "catch_up": catch_up})


def _flight_labels(actions: list[np.ndarray], stored: list[int], horizon: int) -> np.ndarray:
    """(len(stored), horizon, 2): the commands flown from each stored step of one finished
    episode on, its last command held past the episode's end."""
    flown = np.stack(actions)
    pad = np.repeat(flown[-1:], horizon, axis=0)
    return np.stack([np.concatenate([flown[t:t + horizon], pad])[:horizon] for t in stored])


def collect_flight_plans(
    teacher: ConvPolicyNet, steps: int, horizon: int, cfg: DistillConfig | None = None,
    sim: SimConfig | None = None, world: EnvFactory = BUILTIN, every: int = 1,
    progress: bool = True,
) -> Dataset:
    """The teacher flies `world` until `steps` observations (every `every`-th step of each
    episode) are stored, each labelled with the teacher's next `horizon` commands along its
    own flight; see the module docstring. Episodes are finished before they are stored, so
    every label is whole."""
    cfg = cfg or DistillConfig()
    sim = sim or SimConfig(difficulty=cfg.difficulty)
    if steps < 1 or every < 1 or horizon < 1:
        raise ValueError(f"steps, every and horizon must be >= 1, got {steps}, {every}, "
                         f"{horizon}")
    rng = np.random.default_rng(cfg.collect_seed)
    envs = collection_worlds(cfg, sim, world, steps)
    n_envs = len(envs)
    episodes = itertools.count()
    ep_id = [next(episodes) for _ in range(n_envs)]
    obs = np.stack([env.reset(seed=training_world(cfg, e))[0] for env, e in zip(envs, ep_id)])
    frames: list[list[np.ndarray]] = [[] for _ in range(n_envs)]
    flown: list[list[np.ndarray]] = [[] for _ in range(n_envs)]
    keep_obs: list[np.ndarray] = []
    keep_plan: list[np.ndarray] = []
    keep_ep: list[int] = []
    with Progress(disable=not progress) as bar:
        task = bar.add_task("collect flight plans", total=steps)
        while len(keep_obs) < steps:
            acts = _teacher_actions(teacher, obs)
            for e, env in enumerate(envs):
                frames[e].append(obs[e].copy())
                flown[e].append(acts[e])
                obs[e], _, term, trunc, _ = env.step(acts[e])
                if not (term or trunc):
                    continue
                stored = list(range(0, len(flown[e]), every))
                keep_obs += [frames[e][t] for t in stored]
                keep_plan.append(_flight_labels(flown[e], stored, horizon))
                keep_ep += [ep_id[e]] * len(stored)
                frames[e], flown[e], ep_id[e] = [], [], next(episodes)
                obs[e] = env.reset(seed=training_world(cfg, ep_id[e]))[0]
            bar.update(task, completed=min(len(keep_obs), steps))
    for env in envs:
        env.close()
    return _dataset(teacher, np.stack(keep_obs[:steps]), np.concatenate(keep_plan)[:steps],
                    np.array(keep_ep[:steps]), np.zeros(steps, bool), rng, cfg, sim,
                    {"plan_steps": int(horizon), "latencies": [0.0], "every": int(every),
                     "labels_from": "flight", "world": world.name, "noise_levels": [0.0],
                     "burst_prob": 0.0})


def _dataset(teacher: ConvPolicyNet, obs: np.ndarray, plans: np.ndarray, episode: np.ndarray,
             perturbed: np.ndarray, rng: np.random.Generator, cfg: DistillConfig,
             sim: SimConfig, extra: dict[str, Any]) -> Dataset:
    feat, lat, _ = teacher_labels(teacher, obs)
    holdout, n_hold = holdout_episodes(episode, cfg.holdout_fraction, rng)
    meta = {
        "data_version": DATA_VERSION, "steps": int(len(obs)),
        "episodes": int(len(np.unique(episode))), "holdout_episodes": int(n_hold),
        "holdout_steps": int(holdout.sum()), "perturbed_share": float(perturbed.mean()),
        "collect_seed": cfg.collect_seed, "noise_levels": list(cfg.noise_levels),
        "burst_prob": cfg.burst_prob, "burst_len": [cfg.burst_min, cfg.burst_max],
        "sim": to_dict(sim), **extra,
    }
    return Dataset(obs, feat.astype(np.float16), lat, plans.reshape(len(obs), -1)
                   .astype(np.float32), episode.astype(np.int32), perturbed, holdout, meta)
