"""bench/teacher/failures.py: how a teacher's failed episodes ended."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

from ciphernav.config import SimConfig
from ciphernav.sim import obstacle_nav

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "teacher" / "failures.py"
TEACHER = Path("src/ciphernav/assets/teacher.zip")


def _load_script():
    spec = importlib.util.spec_from_file_location("failures", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_a_wall_across_the_corridor_fails_every_episode_as_an_obstacle_collision(
        closed_corridor):
    result = _load_script().fly(TEACHER, seed=0, episodes=2)
    assert result["success_rate"] == 0.0 and result["endings"] == {"obstacle": 2}
    assert all(13.0 < f["position"][0] < 15.5 for f in result["failures"])
    lateral, vertical = result["mean_abs_command"]
    assert 0.0 < lateral <= 1.0 and 0.0 <= vertical <= 1.0  # it steers at the wall


def test_each_way_out_is_named_by_where_the_drone_ended():
    fw, cfg = _load_script(), SimConfig()
    env = obstacle_nav.ObstacleNavEnv(config=cfg)
    env.reset(seed=1)
    free = {"out_of_corridor": False}
    env.pos = np.array([20.0, 0.0, cfg.drone_radius / 2])
    assert fw.ending(cfg, env, free, truncated=False) == "floor"
    env.pos = np.array([20.0, 0.0, cfg.ceiling])
    assert fw.ending(cfg, env, free, truncated=False) == "ceiling"
    assert fw.ending(cfg, env, {"out_of_corridor": True}, truncated=False) == "corridor"
    assert fw.ending(cfg, env, free, truncated=True) == "time"
