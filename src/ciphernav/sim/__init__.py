"""Simulated worlds for the drone: the built-in obstacle field and the AirSim adapter."""

from gymnasium.envs.registration import register, registry

ENV_ID = "ciphernav/ObstacleNav-v0"

if ENV_ID not in registry:
    register(id=ENV_ID, entry_point="ciphernav.sim.obstacle_nav:ObstacleNavEnv")

__all__ = ["ENV_ID"]
