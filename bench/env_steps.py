"""Environment steps per second of each world in one process, random commands.

Usage: python bench/env_steps.py [--env builtin,pyflyt] [--steps 20000] [--repeats 5]
                                 [--json runs/bench/env_steps.json]
Targets: the built-in world (`ciphernav/ObstacleNav-v0`, issue 2) at least 2,000 steps/s on the
2-core development machine. The PyFlyt world (`ciphernav/PyFlytNav-v0`, issue 22) is reported
as measured: each step is one 0.1 s control period, 12 flight-controller ticks and 24 PyBullet
physics steps plus a rendered depth frame. Before timing, each process flies `--warmup` steps
(numba compiles PyFlyt's controllers on first use); a reset inside the timed loop is counted.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from ciphernav.provenance import write_json
from ciphernav.sim.worlds import env_factory


def measure(world: str, steps: int, seed: int, warmup: int) -> float:
    env = env_factory(world).make()
    rng = np.random.default_rng(seed)
    try:
        env.reset(seed=seed)
        for a in rng.uniform(-1, 1, (warmup, 2)).astype(np.float32):
            *_, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        actions = rng.uniform(-1, 1, (steps, 2)).astype(np.float32)
        start = time.perf_counter()
        for a in actions:
            *_, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        return steps / (time.perf_counter() - start)
    finally:
        env.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="builtin", help="worlds, comma-separated: "
                        "builtin, pyflyt")
    parser.add_argument("--steps", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=200)
    parser.add_argument("--json", default="runs/bench/env_steps.json")
    args = parser.parse_args()
    worlds = {}
    for world in args.env.split(","):
        rates = [measure(world, args.steps, seed, args.warmup) for seed in range(args.repeats)]
        worlds[world] = {"steps_per_second": {"median": statistics.median(rates),
                                              "min": min(rates), "max": max(rates)}}
        print(f"{world} env steps/s: median {statistics.median(rates):.0f} "
              f"(min {min(rates):.0f}, max {max(rates):.0f})")
    write_json(args.json, {"steps_per_repeat": args.steps, "repeats": args.repeats,
                           "warmup_steps": args.warmup, "worlds": worlds})
    print(f"-> {args.json}")


if __name__ == "__main__":
    main()
