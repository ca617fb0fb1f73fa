"""How a teacher fails: each evaluation world it does not fly, with the way it ended.

    python bench/teacher/failures.py --policy T.zip --seed 6 --episodes 400 --json OUT.json

The worlds are those `ciphernav evaluate --seed S --episodes N` flies, in lockstep. An episode
that does not reach the goal ends as `obstacle` (closer to an obstacle than the drone's
radius), `floor`, `ceiling`, `corridor` (out of the corridor's walls) or `time` (the step
limit); each failure is listed with where the drone was (x, y, z in metres) and its lateral
and vertical velocity (m/s) at that step. Beside them, how hard the teacher steers: the mean
absolute lateral and vertical command over every step flown (`mean_abs_command`; commands are
in [-1, 1]), which is what a drone holding a command keeps applying while it waits.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.config import SimConfig
from ciphernav.provenance import write_json
from ciphernav.rl.policy import load_teacher
from ciphernav.sim.evaluation import evaluation_seed
from ciphernav.sim.obstacle_nav import ObstacleNavEnv


def ending(cfg: SimConfig, env: ObstacleNavEnv, info: dict[str, Any], truncated: bool) -> str:
    """How an episode that did not succeed ended."""
    z = float(env.pos[2])
    if truncated:
        return "time"
    if info["out_of_corridor"]:
        return "corridor"
    if z < cfg.drone_radius:
        return "floor"
    return "ceiling" if z > cfg.ceiling - cfg.drone_radius else "obstacle"


def fly(policy: Path, seed: int, episodes: int) -> dict[str, Any]:
    """The failures of `policy` over `episodes` evaluation worlds of `seed`."""
    model, cfg, failures, commands = load_teacher(policy), SimConfig(), [], []
    for e in range(episodes):
        env = ObstacleNavEnv(config=cfg)
        obs, _ = env.reset(seed=evaluation_seed(seed, e))
        terminated = truncated = False
        while not (terminated or truncated):
            action = model.predict(obs[None], deterministic=True)[0][0]
            commands.append(np.clip(action, -1.0, 1.0))
            obs, _, terminated, truncated, info = env.step(action)
        if not info["is_success"]:
            failures.append({"episode": e, "ending": ending(cfg, env, info, truncated),
                             "position": env.pos.round(2).tolist(),
                             "velocity": env.vel.round(2).tolist()})
            print(failures[-1], flush=True)
    counts = collections.Counter(f["ending"] for f in failures)
    return {"policy": str(policy), "seed": seed, "episodes": episodes,
            "success_rate": 1 - len(failures) / episodes, "endings": dict(counts),
            "mean_abs_command": np.abs(np.asarray(commands, float)).mean(axis=0).round(4).tolist(),
            "failures": failures}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", type=Path, required=True, help="a teacher zip")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed")
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--json", type=Path, required=True)
    args = ap.parse_args()
    result = fly(args.policy, args.seed, args.episodes)
    print(f"success {result['success_rate']:.4f}; failures {result['endings']}; mean |command| "
          f"{result['mean_abs_command']} -> "
          f"{write_json(args.json, result)}")


if __name__ == "__main__":
    main()
