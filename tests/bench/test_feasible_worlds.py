"""bench/feasible_worlds.py: the privileged search that bounds any policy's success."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

from ciphernav.config import SimConfig

SCRIPT = Path(__file__).resolve().parents[2] / "bench" / "feasible_worlds.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("feasible_worlds", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["feasible_worlds"] = mod  # its dataclass looks its module up
    spec.loader.exec_module(mod)
    return mod


def test_a_found_path_flies_to_the_goal_in_the_real_world():
    fw = _load_script()
    cfg = SimConfig(goal_distance=30.0, difficulty="hard")
    found = fw.search(7, cfg, 0.1, 0.5, 500)
    assert found.feasible and len(found.commands) in (75, 76)  # 30 m at 0.4 m a step
    assert fw.replayed(7, cfg, found.commands)
    assert not fw.replayed(7, cfg, np.zeros((3, 2)))


def test_a_corridor_closed_by_a_wall_is_not_feasible(closed_corridor):
    fw = _load_script()
    found = fw.search(0, SimConfig(goal_distance=30.0), 0.1, 0.5, 500)
    assert not found.feasible and found.commands.shape == (0, 2)
