"""Simulated worlds for the drone: the built-in obstacle field, the AirSim adapter and the
PyFlyt (PyBullet) world."""

from gymnasium.envs.registration import register, registry

ENV_ID = "ciphernav/ObstacleNav-v0"
AIRSIM_ENV_ID = "ciphernav/AirSimNav-v0"
PYFLYT_ENV_ID = "ciphernav/PyFlytNav-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="ciphernav.sim.obstacle_nav:ObstacleNavEnv")
if AIRSIM_ENV_ID not in registry:
    register(id=AIRSIM_ENV_ID, entry_point="ciphernav.sim.airsim:AirSimNavEnv")
if PYFLYT_ENV_ID not in registry:
    register(id=PYFLYT_ENV_ID, entry_point="ciphernav.sim.pyflyt_nav:PyFlytNavEnv")

__all__ = ["AIRSIM_ENV_ID", "ENV_ID", "PYFLYT_ENV_ID"]
