"""`ciphernav latency-sweep`: closed-loop success against the latency of each decision.

Each policy (a model file: the teacher zip, a student, an FHE-aware student, a plan student)
flies the same `episodes` evaluation worlds (evaluation seed `seed`) at each latency L, as
`sim.latency` states: the world moves on while a decision is computed; a one-action policy
holds its last command, a plan policy flies its plan from the time of its frame (catching up
with it where the world does, or as `catch_up` says). Straight
flight (never steering) is the floor every curve is read against. The worlds are the
built-in obstacle world's unless `world` names another (PyFlyt, AirSim).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ciphernav.config import SimConfig
from ciphernav.rl.policies import load_batch_policy
from ciphernav.sim.evaluation import (
    BUILTIN,
    BatchPolicy,
    EnvFactory,
    evaluate_policy,
    straight_policy,
)
from ciphernav.sim.latency import DEFAULT_LATENCIES, Latency

STRAIGHT = "straight flight"


@dataclass(frozen=True)
class SweepPoint:
    """One policy at one latency over the sweep's worlds."""

    policy: str
    latency_seconds: float
    success_rate: float
    collision_rate: float
    mean_steps: float
    decisions: int
    late_plans: int
    held_steps: int


def sweep_policy(name: str, policy: BatchPolicy, latencies: Sequence[float], episodes: int,
                 seed: int, sim: SimConfig | None = None, in_flight: int = 1,
                 on_point: Callable[[SweepPoint], None] | None = None,
                 world: EnvFactory = BUILTIN, catch_up: bool | None = None) -> list[SweepPoint]:
    """`policy` at each latency, on the same worlds."""
    points = []
    for seconds in latencies:
        r = evaluate_policy(policy, episodes, seed, sim, world=world,
                            latency=Latency(float(seconds)), in_flight=in_flight,
                            catch_up=catch_up)
        point = SweepPoint(name, float(seconds), float(r["success_rate"]),
                           float(r["collision_rate"]), float(r["mean_steps"]),
                           int(r["decisions"]), int(r["late_plans"]), int(r["held_steps"]))
        points.append(point)
        if on_point is not None:
            on_point(point)
    return points


def latency_sweep(policies: dict[str, Path], latencies: Sequence[float] = DEFAULT_LATENCIES,
                  episodes: int = 100, seed: int = 0, sim: SimConfig | None = None,
                  in_flight: int = 1, on_point: Callable[[SweepPoint], None] | None = None,
                  world: EnvFactory = BUILTIN, catch_up: bool | None = None) -> dict[str, Any]:
    """Every policy (name -> model file) and straight flight at every latency (JSON-ready)."""
    if not policies:
        raise ValueError("give at least one policy")
    for seconds in latencies:
        Latency(float(seconds))
    points = sweep_policy(STRAIGHT, straight_policy, [0.0], episodes, seed, sim, 1, on_point,
                          world)
    for name, path in policies.items():
        points += sweep_policy(name, load_batch_policy(path), latencies, episodes, seed, sim,
                               in_flight, on_point, world, catch_up)
    return {"world": world.name, "episodes": episodes, "seed": seed, "in_flight": in_flight,
            "catch_up": world.catches_up(catch_up),
            "latencies": [float(s) for s in latencies],
            "policies": {name: str(path) for name, path in policies.items()},
            "points": [asdict(p) for p in points]}


def curves(result: dict[str, Any]) -> dict[str, tuple[list[float], list[float]]]:
    """Per policy: (latencies, success rates), from a sweep's JSON."""
    out: dict[str, tuple[list[float], list[float]]] = {}
    for p in result["points"]:
        xs, ys = out.setdefault(p["policy"], ([], []))
        xs.append(p["latency_seconds"])
        ys.append(p["success_rate"])
    return out
