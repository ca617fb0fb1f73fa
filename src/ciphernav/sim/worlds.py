"""The worlds a command can fly, by name: the built-in obstacle field, AirSim, PyFlyt.

`env_factory(name)` is the one place that turns a `--env` value into an `EnvFactory`. A world
whose simulator is missing is refused here, before any environment is made, with the error
that names what to install (`AirSimError` when made, `PyFlytError` at once).
"""

from __future__ import annotations

from ciphernav.config import AirSimConfig
from ciphernav.sim.airsim import airsim_factory
from ciphernav.sim.evaluation import BUILTIN, EnvFactory
from ciphernav.sim.pyflyt_nav import pyflyt_factory

WORLDS = ("builtin", "airsim", "pyflyt")


def env_factory(world: str = "builtin", airsim: AirSimConfig | None = None) -> EnvFactory:
    """The world a command flies: `builtin` (the default), `airsim` or `pyflyt`."""
    if world == "builtin":
        return BUILTIN
    if world == "airsim":
        return airsim_factory(airsim)
    if world == "pyflyt":
        return pyflyt_factory()
    raise ValueError(f"unknown world {world!r}: choose one of {', '.join(WORLDS)}")
