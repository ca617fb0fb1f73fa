"""The `--env` option of the commands that fly a world (train, evaluate, collect, distill-fhe,
compile, fly), and its conversion into an `EnvFactory`.

An unknown name is a `typer.BadParameter` (exit code 2); a world whose simulator is missing
(PyFlyt not installed) or fails while flown stops with its message and exit code 1.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape

from ciphernav.config import AirSimConfig

if TYPE_CHECKING:
    from ciphernav.sim.evaluation import EnvFactory

console = Console()

ENV = typer.Option("builtin", "--env", help="builtin (the obstacle world), airsim (a running "
                   "Cosys-AirSim simulator; needs the airsim extra) or pyflyt (the obstacle "
                   "world in PyFlyt on PyBullet; needs the pyflyt extra)")
AIRSIM_HOST = typer.Option(AirSimConfig.host, "--airsim-host", help="the simulator's address")
AIRSIM_PORT = typer.Option(AirSimConfig.port, "--airsim-port", help="the simulator's RPC port")
AIRSIM_VEHICLE = typer.Option(AirSimConfig.vehicle, "--airsim-vehicle",
                              help="vehicle name in settings.json (empty: the default one)")
AIRSIM_CAMERA = typer.Option(AirSimConfig.camera, "--airsim-camera",
                             help="depth camera name in settings.json")


def world_named(env: str, airsim: AirSimConfig | None = None) -> EnvFactory:
    """The world `--env` names (AirSim at `airsim`, default: its default address)."""
    from ciphernav.sim.pyflyt_nav import PyFlytError
    from ciphernav.sim.worlds import WORLDS, env_factory

    if env not in WORLDS:
        raise typer.BadParameter(f"--env must be one of {', '.join(WORLDS)}, got {env!r}")
    try:
        return env_factory(env, airsim or AirSimConfig())
    except PyFlytError as exc:
        raise unavailable(env, exc) from exc


def unavailable(env: str, exc: Exception) -> typer.Exit:
    """A world whose simulator is missing or misbehaves: its message, exit status 1."""
    console.print(f"[red]cannot fly in {env}:[/] {escape(str(exc))}")
    return typer.Exit(1)


def world_errors() -> tuple[type[Exception], ...]:
    """What a world raises when its simulator cannot be flown."""
    from ciphernav.sim.airsim import AirSimError
    from ciphernav.sim.pyflyt_nav import PyFlytError

    return AirSimError, PyFlytError
