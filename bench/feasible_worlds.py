"""Which evaluation worlds can be flown at all: the ceiling of any policy's success in
`ciphernav/ObstacleNav-v0`, found by a privileged search over the world's own dynamics.

    python bench/feasible_worlds.py --episodes 200 --seed 0 --json OUT.json
        [--policy src/ciphernav/assets/teacher.zip]   (beside each world: did the policy fly it)

The worlds are those `ciphernav evaluate --seed S --episodes N` flies (`sim.evaluation.
evaluation_seed`), at the default `SimConfig`. For each, a breadth-first search over control
steps from the start state: every state (position, lateral and vertical velocity) is stepped
under each of the 9 commands in {-1, 0, 1}^2 with the world's own velocity response
(`sim.obstacle_nav.velocity_response`). States that break the world's collision rule
(`sim.world.clearances` below the drone's radius, floor, ceiling, corridor walls) are
dropped; the rest are merged to one per cell of (y, z, vy, vz) (`--cell` metres, `--vcell`
m/s), and of more than `--beam` merged states a seeded random `--beam` go on. The forward
speed is constant, so every state of a step shares its x. A world is feasible when some state
passes the goal distance; its commands are then replayed in the real environment
(`env.step`), which must report `is_success`.

So "feasible" is proven (a replayed witness). "Not found" is not proof of the opposite: the
commands are discretised, and merged and beamed states drop paths, so the feasible share is a
lower bound on the share any policy could fly. Worlds not found are searched again with 8 times
the beam before they are counted.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from ciphernav.config import SimConfig
from ciphernav.provenance import write_json
from ciphernav.rl.policies import load_batch_policy
from ciphernav.sim.evaluation import evaluate_policy, evaluation_seed
from ciphernav.sim.obstacle_nav import ObstacleNavEnv, velocity_response
from ciphernav.sim.world import clearances

COMMANDS = np.array([(a, b) for a in (-1.0, 0.0, 1.0) for b in (-1.0, 0.0, 1.0)])


@dataclass(frozen=True)
class Search:
    """The result for one world: found (with its commands), states expanded, seconds."""

    seed: int
    feasible: bool
    commands: np.ndarray
    states: int
    seconds: float


def search(seed: int, cfg: SimConfig, cell: float, vcell: float, beam: int) -> Search:
    """Breadth-first search of one world (module doc)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    env = ObstacleNavEnv(cfg)
    env.reset(seed=seed)
    obs = env.obstacles
    assert obs is not None
    # frontier: y, z, vy, vz, and the index of the (parent, command) that made it
    state = np.array([[0.0, cfg.start_height, 0.0, 0.0]])
    history: list[tuple[np.ndarray, np.ndarray]] = []
    x, expanded, r = 0.0, 0, cfg.drone_radius
    while state.size:
        n = len(state)
        parent = np.repeat(np.arange(n), len(COMMANDS))
        vel = velocity_response(cfg, state[parent, 2:], np.tile(COMMANDS, (n, 1)))
        pos = state[parent, :2] + cfg.dt * vel
        x += cfg.dt * cfg.forward_speed
        expanded += len(pos)
        clear = clearances(obs, x, pos[:, 0], pos[:, 1], cfg.clearance_distance)
        ok = ((clear >= r) & (pos[:, 1] >= r) & (pos[:, 1] <= cfg.ceiling - r)
              & (np.abs(pos[:, 0]) <= cfg.corridor_half_width - r))
        nxt = np.concatenate([pos, vel], axis=1)[ok]
        made = np.stack([parent[ok], np.tile(np.arange(len(COMMANDS)), n)[ok]], axis=1)
        keys = np.concatenate([np.round(nxt[:, :2] / cell), np.round(nxt[:, 2:] / vcell)], 1)
        _, first = np.unique(keys, axis=0, return_index=True)
        if len(first) > beam:
            first = rng.choice(first, beam, replace=False)
        state, made = nxt[first], made[first]
        history.append((made[:, 0], made[:, 1]))
        if state.size and x >= cfg.goal_distance:
            return Search(seed, True, _commands(history), expanded, time.perf_counter() - t0)
    return Search(seed, False, np.zeros((0, 2)), expanded, time.perf_counter() - t0)


def _commands(history: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The commands that lead to state 0 of the last step, first to last."""
    out, i = [], 0
    for parents, commands in reversed(history):
        out.append(COMMANDS[commands[i]])
        i = int(parents[i])
    return np.array(out[::-1])


def replayed(seed: int, cfg: SimConfig, commands: np.ndarray) -> bool:
    """Whether the real environment flies `commands` to the goal."""
    env = ObstacleNavEnv(cfg)
    env.reset(seed=seed)
    info: dict = {}
    for a in commands:
        _, _, terminated, truncated, info = env.step(a.astype(np.float32))
        if terminated or truncated:
            break
    return bool(info.get("is_success", False))


def policy_success(path: str, seed: int, episodes: int) -> list[bool]:
    """Per world, whether the policy at `path` flies it (lockstep, as `ciphernav evaluate`)."""
    policy = load_batch_policy(path)
    return [evaluate_policy(policy, 1, seed, first_episode=e)["success_rate"] == 1.0
            for e in range(episodes)]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed of the worlds")
    ap.add_argument("--cell", type=float, default=0.1, help="merge states per this many m")
    ap.add_argument("--vcell", type=float, default=0.5, help="and per this many m/s")
    ap.add_argument("--beam", type=int, default=2000, help="most states kept per step")
    ap.add_argument("--policy", help="also fly this policy on each world (teacher.zip, .pt)")
    ap.add_argument("--json", required=True)
    args = ap.parse_args()
    cfg = SimConfig()
    results = []
    for e in range(args.episodes):
        seed = evaluation_seed(args.seed, e)
        s = search(seed, cfg, args.cell, args.vcell, args.beam)
        if not s.feasible:
            s = search(seed, cfg, args.cell, args.vcell, 8 * args.beam)
        if s.feasible and not replayed(s.seed, cfg, s.commands):
            raise SystemExit(f"world {e}: the search's path does not replay in the env")
        results.append(s)
        print(f"world {e}: {'feasible' if s.feasible else 'not found'} "
              f"({s.states} states, {s.seconds:.1f} s)", file=sys.stderr, flush=True)
    flown = policy_success(args.policy, args.seed, args.episodes) if args.policy else None
    feasible = [s.feasible for s in results]
    out = {"seed": args.seed, "episodes": args.episodes, "cell": args.cell,
           "vcell": args.vcell, "beam": args.beam, "feasible_share": float(np.mean(feasible)),
           "not_found": [e for e, f in enumerate(feasible) if not f],
           "seconds": float(sum(s.seconds for s in results))}
    if flown is not None:
        out |= {"policy": args.policy, "policy_success": float(np.mean(flown)),
                "policy_failed_feasible": [e for e, (f, p) in enumerate(zip(feasible, flown))
                                           if f and not p],
                "policy_flew_not_found": [e for e, (f, p) in enumerate(zip(feasible, flown))
                                          if p and not f]}
    path = write_json(args.json, out)
    print(f"feasible {out['feasible_share']:.3f} of {args.episodes} worlds -> {path}",
          file=sys.stderr)


if __name__ == "__main__":
    main()
