"""`ciphernav train`, `ciphernav evaluate`, `ciphernav demo` (encrypted, from serve_commands)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape

from ciphernav.cli import serve_commands
from ciphernav.config import DIFFICULTIES, AirSimConfig, PPOConfig, SimConfig

if TYPE_CHECKING:
    from ciphernav.sim.airsim import AirSimError
    from ciphernav.sim.evaluation import EnvFactory

console = Console()

# The world options, shared by train and evaluate.
ENV = typer.Option("builtin", "--env", help="builtin (the obstacle world) or airsim (a running "
                   "Cosys-AirSim simulator; needs the airsim extra)")
AIRSIM_HOST = typer.Option(AirSimConfig.host, "--airsim-host", help="the simulator's address")
AIRSIM_PORT = typer.Option(AirSimConfig.port, "--airsim-port", help="the simulator's RPC port")
AIRSIM_VEHICLE = typer.Option(AirSimConfig.vehicle, "--airsim-vehicle",
                              help="vehicle name in settings.json (empty: the default one)")
AIRSIM_CAMERA = typer.Option(AirSimConfig.camera, "--airsim-camera",
                             help="depth camera name in settings.json")


def _world(env: str, host: str, port: int, vehicle: str, camera: str) -> EnvFactory:
    from ciphernav.sim.airsim import WORLDS, env_factory

    if env not in WORLDS:
        raise typer.BadParameter(f"--env must be one of {', '.join(WORLDS)}, got {env!r}")
    return env_factory(env, AirSimConfig(host=host, port=port, vehicle=vehicle, camera=camera))


def _unavailable(exc: AirSimError) -> typer.Exit:
    console.print(f"[red]cannot fly in AirSim:[/] {escape(str(exc))}")
    return typer.Exit(1)


def train_cmd(
    out: Path = typer.Option(..., "--out", help="run folder, e.g. runs/NAME"),
    timesteps: int = typer.Option(PPOConfig.timesteps, help="PPO environment steps"),
    n_envs: int = typer.Option(None, help=f"parallel worlds (processes); default "
                               f"{PPOConfig.n_envs}, 1 in AirSim (one vehicle)"),
    seed: int = typer.Option(PPOConfig.seed),
    difficulty: str = typer.Option(PPOConfig.difficulty, help="/".join(DIFFICULTIES)),
    eval_episodes: int = typer.Option(PPOConfig.eval_episodes),
    env: str = ENV,
    airsim_host: str = AIRSIM_HOST,
    airsim_port: int = AIRSIM_PORT,
    airsim_vehicle: str = AIRSIM_VEHICLE,
    airsim_camera: str = AIRSIM_CAMERA,
) -> None:
    """Train the teacher with PPO; writes teacher.zip and train.json under OUT."""
    from ciphernav.rl.train import train
    from ciphernav.sim.airsim import AirSimError

    world = _world(env, airsim_host, airsim_port, airsim_vehicle, airsim_camera)
    limit = world.max_envs
    if n_envs is None:
        n_envs = PPOConfig.n_envs if limit is None else min(PPOConfig.n_envs, limit)
    if limit is not None and n_envs > limit:
        raise typer.BadParameter(f"the {world.name} world flies at most {limit} env(s) at once",
                                 param_hint="--n-envs")
    cfg = PPOConfig(timesteps=timesteps, n_envs=n_envs, seed=seed, difficulty=difficulty,
                    eval_episodes=eval_episodes)
    try:
        result = train(cfg, out, progress=sys.stdout.isatty(), world=world)
    except AirSimError as exc:
        raise _unavailable(exc) from exc
    ev, base = result["evaluation"], result["straight_flight"]
    console.print(
        f"teacher: success {ev['success_rate']:.2f} over {ev['episodes']} episodes "
        f"(straight flight {base['success_rate']:.2f}); {result['wall_seconds']:.0f} s -> {out}"
    )


def evaluate_cmd(
    policy: Path = typer.Option(..., "--policy", help="a model file (teacher.zip, student*.pt)"),
    episodes: int = typer.Option(100),
    seed: int = typer.Option(0, help="evaluation seed (worlds disjoint from training)"),
    difficulty: str = typer.Option(SimConfig.difficulty, help="/".join(DIFFICULTIES)),
    json_out: Path = typer.Option(None, "--json", help="write the figures here"),
    env: str = ENV,
    airsim_host: str = AIRSIM_HOST,
    airsim_port: int = AIRSIM_PORT,
    airsim_vehicle: str = AIRSIM_VEHICLE,
    airsim_camera: str = AIRSIM_CAMERA,
) -> None:
    """Fly a policy over evaluation worlds: success rate, collisions, return, steps."""
    from ciphernav.provenance import write_json
    from ciphernav.rl.policies import load_batch_policy
    from ciphernav.sim.airsim import AirSimError
    from ciphernav.sim.evaluation import evaluate_policy

    world = _world(env, airsim_host, airsim_port, airsim_vehicle, airsim_camera)
    act = load_batch_policy(policy)
    try:
        result = evaluate_policy(act, episodes, seed, SimConfig(difficulty=difficulty),
                                 world=world)
    except AirSimError as exc:
        raise _unavailable(exc) from exc
    if json_out is not None:
        write_json(json_out, {**result, "policy": str(policy), "seed": seed,
                              "difficulty": difficulty, "world": world.name})
    console.print_json(data=result)


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("evaluate")(evaluate_cmd)
    app.command("demo")(serve_commands.demo_cmd)
