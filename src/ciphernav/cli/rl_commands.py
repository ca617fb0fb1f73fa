"""`ciphernav train`, `ciphernav evaluate`, `ciphernav demo` (encrypted, from serve_commands)."""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.console import Console

from ciphernav.cli import serve_commands
from ciphernav.config import DIFFICULTIES, PPOConfig, SimConfig

console = Console()


def train_cmd(
    out: Path = typer.Option(..., "--out", help="run folder, e.g. runs/NAME"),
    timesteps: int = typer.Option(PPOConfig.timesteps, help="PPO environment steps"),
    n_envs: int = typer.Option(PPOConfig.n_envs, help="parallel worlds (processes)"),
    seed: int = typer.Option(PPOConfig.seed),
    difficulty: str = typer.Option(PPOConfig.difficulty, help="/".join(DIFFICULTIES)),
    eval_episodes: int = typer.Option(PPOConfig.eval_episodes),
) -> None:
    """Train the teacher with PPO; writes teacher.zip and train.json under OUT."""
    from ciphernav.rl.train import train

    cfg = PPOConfig(timesteps=timesteps, n_envs=n_envs, seed=seed, difficulty=difficulty,
                    eval_episodes=eval_episodes)
    result = train(cfg, out, progress=sys.stdout.isatty())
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
) -> None:
    """Fly a policy over evaluation worlds: success rate, collisions, return, steps."""
    from ciphernav.provenance import write_json
    from ciphernav.rl.policies import load_batch_policy
    from ciphernav.sim.evaluation import evaluate_policy

    act = load_batch_policy(policy)
    result = evaluate_policy(act, episodes, seed, SimConfig(difficulty=difficulty))
    if json_out is not None:
        write_json(json_out, {**result, "policy": str(policy), "seed": seed,
                              "difficulty": difficulty})
    console.print_json(data=result)


def register(app: typer.Typer) -> None:
    app.command("train")(train_cmd)
    app.command("evaluate")(evaluate_cmd)
    app.command("demo")(serve_commands.demo_cmd)
