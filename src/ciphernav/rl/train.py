"""PPO training of the teacher (Schulman et al. 2017) with Stable-Baselines3.

Rollouts come from `n_envs` worlds in parallel processes (SubprocVecEnv), seeded `seed + i`;
evaluation afterwards uses the reserved evaluation seeds (`ciphernav.sim.evaluation`). The world
is the built-in one unless an `EnvFactory` (e.g. AirSim's) is given.
"""

from __future__ import annotations

import dataclasses
import functools
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv

from ciphernav.config import PPOConfig, SimConfig, save, to_dict
from ciphernav.provenance import write_json
from ciphernav.rl.policy import SharedTrunkExtractor, TeacherPolicy, load_teacher
from ciphernav.sim.delayed import DelayedPlanEnv
from ciphernav.sim.evaluation import (
    BUILTIN,
    EVAL_SEED_BASE,
    EnvFactory,
    evaluate_policy,
    straight_policy,
)
from ciphernav.sim.latency import COMMAND_SIZE, Latency


class RichProgress(BaseCallback):
    """A progress bar over timesteps with the recent success rate of finished episodes.

    Without a bar (`enabled=False`, e.g. in logs) it prints one line every `log_every` steps.
    """

    def __init__(self, total: int, enabled: bool = True, log_every: int = 25_000) -> None:
        super().__init__()
        self.total, self.enabled, self.log_every = total, enabled, log_every
        self.successes: list[bool] = []
        self._next_log = log_every

    def _on_training_start(self) -> None:
        self.bar = Progress(
            TextColumn("[bold]train[/]"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
            TextColumn("{task.fields[msg]}"), TimeElapsedColumn(), TimeRemainingColumn(),
            disable=not self.enabled,
        )
        self.bar.start()
        self.task = self.bar.add_task("train", total=self.total, msg="")

    def _on_step(self) -> bool:
        for info, done in zip(self.locals["infos"], self.locals["dones"]):
            if done:
                self.successes.append(bool(info.get("is_success", False)))
        recent = self.successes[-200:]
        msg = f"success(last {len(recent)}) {np.mean(recent):.2f}" if recent else ""
        self.bar.update(self.task, completed=self.num_timesteps, msg=msg)
        if not self.enabled and self.num_timesteps >= self._next_log:
            self._next_log += self.log_every
            print(f"train {self.num_timesteps}/{self.total} {msg}", flush=True)
        return True

    def _on_training_end(self) -> None:
        self.bar.stop()


def learning_rate(cfg: PPOConfig) -> float | Callable[[float], float]:
    """The PPO learning rate: constant, or linear from `learning_rate` at the start to
    `learning_rate_final` at the end (SB3 passes the fraction of the run remaining, 1 -> 0)."""
    if cfg.learning_rate_final is None:
        return cfg.learning_rate
    return linear(cfg.learning_rate, cfg.learning_rate_final)


def linear(start: float, final: float) -> Callable[[float], float]:
    """A value going linearly from `start` to `final` as SB3's `remaining` goes from 1 to 0."""
    return lambda remaining: final + (start - final) * remaining


def entropy_coefficient(cfg: PPOConfig) -> Callable[[float], float]:
    """The entropy bonus at a fraction `remaining` of the run still to go (1 -> 0): constant
    `ent_coef`, or linear from it to `ent_coef_final`."""
    final = cfg.ent_coef if cfg.ent_coef_final is None else cfg.ent_coef_final
    return linear(cfg.ent_coef, final)


class EntropySchedule(BaseCallback):
    """Sets PPO's `ent_coef` before each update from `entropy_coefficient` (SB3 keeps it a
    constant; its updates read the attribute)."""

    def __init__(self, cfg: PPOConfig, total: int) -> None:
        super().__init__()
        self.schedule, self.total = entropy_coefficient(cfg), total

    def _set(self, remaining: float) -> None:
        assert isinstance(self.model, PPO)
        self.model.ent_coef = self.schedule(remaining)

    def _on_training_start(self) -> None:
        self._set(1.0)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        self._set(max(1.0 - self.num_timesteps / self.total, 0.0))


def make_model(cfg: PPOConfig, sim: SimConfig | None = None, world: EnvFactory = BUILTIN) -> PPO:
    """A fresh PPO learner on `cfg.n_envs` parallel worlds."""
    if cfg.seed + cfg.n_envs >= EVAL_SEED_BASE:
        raise ValueError("training seeds must stay below the evaluation seeds")
    if world.max_envs is not None and cfg.n_envs > world.max_envs:
        raise ValueError(f"the {world.name} world flies at most {world.max_envs} env(s) at once, "
                         f"n_envs is {cfg.n_envs}")
    sim = sim or SimConfig(difficulty=cfg.difficulty)
    delayed: Callable[[gym.Env], gym.Env] | None = None
    if cfg.plan > 1 or cfg.latency > 0:
        delayed = functools.partial(DelayedPlanEnv, plan=cfg.plan, latency=cfg.latency, dt=sim.dt,
                                    catch_up=world.catch_up)
    env = training_envs(cfg, sim, world, delayed)
    hyper: dict[str, Any] = {
        "n_steps": cfg.n_steps, "batch_size": cfg.batch_size, "n_epochs": cfg.n_epochs,
        "learning_rate": learning_rate(cfg), "gamma": cfg.gamma, "gae_lambda": cfg.gae_lambda,
        "clip_range": cfg.clip_range, "ent_coef": cfg.ent_coef, "vf_coef": cfg.vf_coef,
        "max_grad_norm": cfg.max_grad_norm}
    if not cfg.init:
        return PPO(TeacherPolicy, env, seed=cfg.seed, device="cpu", verbose=0,
                   policy_kwargs={"log_std_init": cfg.log_std_init}, **hyper)
    if plan_size(load_teacher(cfg.init)) == cfg.plan:
        # fine-tuning: the teacher's weights (and log std), this run's hyperparameters
        model = load_teacher(cfg.init, env=env, hyper=hyper)
        model.set_random_seed(cfg.seed)
    else:
        model = PPO(TeacherPolicy, env, seed=cfg.seed, device="cpu", verbose=0, **hyper)
        grow_plan(model, load_teacher(cfg.init))
    if cfg.init_log_std is not None:
        with torch.no_grad():
            model.policy.log_std.fill_(cfg.init_log_std)
    if isinstance(model.policy, TeacherPolicy):
        model.policy.norm_frozen = cfg.freeze_norm
    if isinstance(model.policy.mlp_extractor, SharedTrunkExtractor):
        model.policy.mlp_extractor.critic_detached = cfg.detach_critic
    return model


def training_envs(cfg: PPOConfig, sim: SimConfig, world: EnvFactory,
                  wrapper: Callable[[gym.Env], gym.Env] | None) -> VecEnv:
    """`cfg.n_envs` training worlds in parallel processes (one: in this process), as SB3's
    `make_vec_env` makes them (world i seeded `seed + i`, under a Monitor, then `wrapper`),
    each made with its own `training_options` (a world such as PyFlyt's takes options only
    when it is made)."""
    def maker(rank: int, options: dict[str, Any]) -> Callable[[], gym.Env]:
        def make() -> gym.Env:
            env: gym.Env = Monitor(world.make(config=dataclasses.replace(sim, **options)))
            env.action_space.seed(cfg.seed + rank)
            return wrapper(env) if wrapper is not None else env
        return make

    vec_cls = SubprocVecEnv if cfg.n_envs > 1 else DummyVecEnv
    env = vec_cls([maker(i, o) for i, o in enumerate(training_options(cfg))])
    env.seed(cfg.seed)
    return env


def training_options(cfg: PPOConfig) -> list[dict[str, Any]]:
    """What each training world changes from the validation world: its reward terms
    (`train_rewards`) and its difficulty (`train_difficulties` in turn)."""
    levels = cfg.train_difficulties
    return [{**cfg.train_rewards, **({"difficulty": levels[i % len(levels)]} if levels else {})}
            for i in range(cfg.n_envs)]


def plan_size(model: PPO) -> int:
    """How many commands a teacher's action is (1: one command)."""
    shape = model.action_space.shape
    assert shape is not None
    return int(np.prod(shape)) // COMMAND_SIZE


def grow_plan(model: PPO, teacher: PPO) -> None:
    """Start `model` (a plan of P commands) as `teacher` (a plan of p, P a multiple of p):
    every layer as trained, the action head and its log std tiled, so that each of the plan's
    steps starts as the teacher's command."""
    big, small = plan_size(model), plan_size(teacher)
    if big % small:
        raise ValueError(f"a plan of {big} commands cannot start from a teacher of {small}")
    state = teacher.policy.state_dict()
    for name in ("action_net.weight", "action_net.bias", "log_std"):
        reps = (big // small,) + (1,) * (state[name].dim() - 1)
        state[name] = state[name].repeat(*reps)
    model.policy.load_state_dict(state)


def teacher_batch_policy(model: PPO):
    """The teacher's deterministic action (distribution mean, clipped) for a batch."""
    def act(obs: np.ndarray) -> np.ndarray:
        return model.predict(obs, deterministic=True)[0]
    return act


VALIDATION_SEED = 9  # evaluation-seed worlds that pick a checkpoint; figures are reported on seed 0


def _steps(path: Path) -> int:
    return int(path.stem.split("_")[1])


def select_checkpoint(out: Path, cfg: PPOConfig, sim: SimConfig,
                      world: EnvFactory = BUILTIN) -> dict[str, Any]:
    """Copy to `out/teacher.zip` whichever of the run's checkpoints and its final model
    (`teacher_final.zip`) has the highest success on validation worlds; ties go to the later."""
    candidates = sorted((out / "checkpoints").glob("teacher_*_steps.zip"), key=_steps)
    candidates.append(out / "teacher_final.zip")
    rows = []
    for path in candidates:
        act = teacher_batch_policy(load_teacher(path))
        score = evaluate_policy(act, cfg.validation_episodes, VALIDATION_SEED, sim, world=world,
                                latency=Latency(cfg.latency))
        rows.append({"file": str(path.relative_to(out)),
                     "validation_success": score["success_rate"]})
    best = max(range(len(rows)), key=lambda i: (rows[i]["validation_success"], i))
    shutil.copyfile(candidates[best], out / "teacher.zip")
    return {"validation_seed": VALIDATION_SEED, "episodes": cfg.validation_episodes,
            "candidates": rows, "chosen": rows[best]["file"]}


def warm_up_critic(model: PPO, steps: int, progress: bool = True) -> None:
    """PPO for `steps` steps with every weight fixed but the value head's (BatchNorm's running
    statistics too); then everything trains again and the step count starts from 0."""
    policy = model.policy
    assert isinstance(policy, TeacherPolicy)
    frozen, policy.norm_frozen = policy.norm_frozen, True
    trainable = [p for p in policy.parameters() if p.requires_grad]
    value = {id(p) for p in policy.value_net.parameters()}
    for p in trainable:
        p.requires_grad_(id(p) in value)
    model.learn(total_timesteps=steps, callback=RichProgress(steps, progress))
    for p in trainable:
        p.requires_grad_(True)
    policy.norm_frozen = frozen


def train(
    cfg: PPOConfig, out: str | Path, progress: bool = True, world: EnvFactory = BUILTIN
) -> dict[str, Any]:
    """Train a teacher, evaluate it and the straight-flight baseline; write the run folder."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.torch_threads)
    sim = SimConfig(difficulty=cfg.difficulty)
    model = make_model(cfg, sim, world)
    start = time.perf_counter()
    if cfg.critic_warmup:
        warm_up_critic(model, cfg.critic_warmup, progress)
    checkpoints = CheckpointCallback(max(cfg.checkpoint_every // cfg.n_envs, 1),
                                     str(out / "checkpoints"), name_prefix="teacher")
    model.learn(total_timesteps=cfg.timesteps,
                callback=CallbackList([RichProgress(cfg.timesteps, progress), checkpoints,
                                       EntropySchedule(cfg, cfg.timesteps)]))
    wall = time.perf_counter() - start
    if model.env is not None:  # set by make_model; SB3 types it optional
        model.env.close()
    model.save(out / "teacher_final.zip")
    save(cfg, out / "ppo_config.json")
    save(sim, out / "sim_config.json")
    result = {"world": world.name, "timesteps": int(model.num_timesteps),
              "wall_seconds": round(wall, 1), "config": to_dict(cfg)}
    return finish_run(out, cfg, sim, result, world)


def finish_run(out: Path, cfg: PPOConfig, sim: SimConfig, result: dict[str, Any],
               world: EnvFactory = BUILTIN) -> dict[str, Any]:
    """Select the teacher on validation worlds, evaluate it and flying straight on seed 0."""
    result["selection"] = select_checkpoint(out, cfg, sim, world)
    teacher = teacher_batch_policy(load_teacher(out / "teacher.zip"))
    delay = Latency(cfg.latency)
    result["evaluation"] = evaluate_policy(teacher, cfg.eval_episodes, 0, sim, world=world,
                                           latency=delay)
    result["straight_flight"] = evaluate_policy(straight_policy, cfg.eval_episodes, 0, sim,
                                                world=world, latency=delay)
    write_json(out / "train.json", result)
    return result
