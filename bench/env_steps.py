"""Environment steps per second of `ciphernav/ObstacleNav-v0` in one process.

Usage: python bench/env_steps.py [--steps 20000] [--json runs/bench/env_steps.json]
Target (issue 2): at least 2,000 steps/s on the 2-core development machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from ciphernav.provenance import write_json
from ciphernav.sim.obstacle_nav import ObstacleNavEnv


def measure(steps: int, seed: int) -> float:
    env = ObstacleNavEnv()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    actions = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
    start = time.perf_counter()
    for a in actions:
        *_, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--json", default="runs/bench/env_steps.json")
    args = parser.parse_args()
    rates = [measure(args.steps, seed) for seed in range(args.repeats)]
    result = {"steps_per_repeat": args.steps, "repeats": args.repeats,
              "steps_per_second": {"median": statistics.median(rates), "min": min(rates),
                                   "max": max(rates)}}
    write_json(args.json, result)
    print(f"env steps/s: median {statistics.median(rates):.0f} "
          f"(min {min(rates):.0f}, max {max(rates):.0f}) -> {args.json}")


if __name__ == "__main__":
    main()
