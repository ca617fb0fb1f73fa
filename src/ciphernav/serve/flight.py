"""Encrypted flights: the drone flies the built-in world with every action computed on the server.

Per step it records the latency split (encrypt, network, server, decrypt), the bytes each way
and how far the decrypted action is from the same Program's plaintext action (`fhe.plain`,
computed here on the drone). Each world is also flown once with the plaintext Program alone,
so the flight's success rate is compared with the same model's in plaintext on the same worlds.
When a step fails (server gone, a response that fails its MAC, a refusal) the drone holds its
last safe command, hover (zero lateral and vertical velocity), records the fault and tries
again on the next step; it never crashes mid-air.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import imageio.v2 as imageio
import numpy as np

from ciphernav.config import SimConfig
from ciphernav.fhe import plain
from ciphernav.serve.client import (
    DroneSession,
    IntegrityError,
    ServerUnavailable,
    encode_observation,
)
from ciphernav.serve.errors import ServeError
from ciphernav.sim.evaluation import evaluation_seed
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

HOVER = np.zeros(2)
ACTION_SIZE = 2


@dataclass
class StepRecord:
    """One step of a flight: the command flown and what the encrypted decision cost."""

    episode: int
    step: int
    action: list[float]
    plain_action: list[float]
    action_diff: float | None
    step_seconds: float | None
    encrypt_seconds: float | None
    network_seconds: float | None
    server_seconds: float | None
    decrypt_seconds: float | None
    bytes_up: int
    bytes_down: int
    fault: str | None = None


def _median(xs: list[float]) -> float | None:
    return float(np.median(xs)) if xs else None


def plain_action(program: Any, obs: np.ndarray) -> np.ndarray:
    """The plaintext Program's action on one observation (`fhe.plain`, range warnings muted:
    a flight is not where calibration is judged)."""
    x = encode_observation(obs, program.input_shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.asarray(plain.run(program, x).output, float).reshape(-1)


def _decide(session: DroneSession, obs: np.ndarray, episode: int, step: int) -> StepRecord:
    reference = plain_action(session.program, obs)
    try:
        r = session.act(obs)
    except (ServerUnavailable, IntegrityError, ServeError) as exc:
        return StepRecord(episode, step, HOVER.tolist(), reference.tolist(), None, None, None,
                          None, None, None, 0, 0, f"{type(exc).__name__}: {exc}")
    action = r.action.reshape(-1)
    return StepRecord(episode, step, action.tolist(), reference.tolist(),
                      float(np.max(np.abs(action - reference))), r.step_seconds,
                      r.encrypt_seconds, r.network_seconds, r.server_seconds, r.decrypt_seconds,
                      r.bytes_up, r.bytes_down)


def fly_plain(program: Any, world: int, sim: SimConfig | None = None) -> dict[str, Any]:
    """One episode of world `world` with every action from the plaintext Program (`fhe.plain`)."""
    env = ObstacleNavEnv(sim)
    obs, info = env.reset(seed=world)
    steps, done = 0, False
    while not done:
        obs, _, term, trunc, info = env.step(np.clip(plain_action(program, obs), -1.0, 1.0))
        steps += 1
        done = term or trunc
    return {"success": bool(info["is_success"]), "steps": steps}


def fly(session: DroneSession, episodes: int, seed: int = 0, sim: SimConfig | None = None,
        gif: Path | None = None, on_step: Callable[[StepRecord], None] | None = None,
        time_budget: float | None = None,
        on_episode: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Fly `episodes` evaluation worlds encrypted; the figures (JSON-ready).

    `gif` records the first episode (camera view beside the top-down map). With
    `time_budget` (seconds of wall time for the whole flight) an episode still flying when it
    runs out is stopped and marked `stopped_by_time_budget` (not a success).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    out_shape = tuple(session.program.shapes()[-1])
    if int(np.prod(out_shape)) != ACTION_SIZE:
        raise ValueError(f"model output {out_shape} is not a {ACTION_SIZE}-value action")
    start = time.monotonic()
    records: list[StepRecord] = []
    summaries = []
    frames: list[np.ndarray] = []
    for e in range(episodes):
        record_gif = gif is not None and e == 0
        env = ObstacleNavEnv(sim, render_mode="rgb_array" if record_gif else None)
        world = evaluation_seed(seed, e)
        obs, info = env.reset(seed=world)
        if record_gif:
            frames.append(env.render())
        total, done, steps, stopped = 0.0, False, [], False
        while not done:
            if time_budget is not None and time.monotonic() - start > time_budget:
                stopped = True
                break
            rec = _decide(session, obs, e, len(steps))
            steps.append(rec)
            if on_step is not None:
                on_step(rec)
            obs, reward, term, trunc, info = env.step(np.clip(rec.action, -1.0, 1.0))
            total += reward
            done = term or trunc
            if record_gif:
                frames.append(env.render())
        records += steps
        ok = [s for s in steps if s.fault is None]
        reference = fly_plain(session.program, world, sim)
        summaries.append({
            "episode": e, "world_seed": world, "steps": len(steps),
            "success": bool(info["is_success"]) and not stopped,
            "stopped_by_time_budget": stopped, "collision": bool(info["collision"]),
            "out_of_corridor": bool(info["out_of_corridor"]), "distance": info["distance"],
            "return": total, "faults": len(steps) - len(ok),
            "median_step_seconds": _median([s.step_seconds for s in ok]),
            "max_action_diff": max((s.action_diff for s in ok), default=None),
            "plaintext_success": reference["success"], "plaintext_steps": reference["steps"],
        })
        if on_episode is not None:
            on_episode(summaries[-1])
    if gif is not None:
        gif.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimsave(gif, [np.asarray(f) for f in frames], duration=0.1, loop=0)
    return summarise(session, summaries, records, seed)


def summarise(session: DroneSession, episodes: list[dict[str, Any]],
              records: list[StepRecord], seed: int) -> dict[str, Any]:
    """The flight's headline figures, per-episode summaries and every step."""
    ok = [r for r in records if r.fault is None]
    faults = [r for r in records if r.fault is not None]
    lat = [r.step_seconds for r in ok]
    diffs = [r.action_diff for r in ok]
    up = session.upload
    success = float(np.mean([e["success"] for e in episodes]))
    plain_success = float(np.mean([e["plaintext_success"] for e in episodes]))
    return {
        "model": session.description["name"],
        "model_digest": session.description["digest"],
        "ckks": session.description["ckks"],
        "seed": seed,
        "episodes": len(episodes),
        "success_rate": success,
        "plaintext_success_rate": plain_success,
        "success_gap_vs_plaintext": plain_success - success,
        "steps": len(records),
        "encrypted_steps": len(ok),
        "faults": len(faults),
        "first_fault": faults[0].fault if faults else None,
        "median_step_seconds": _median(lat),
        "p95_step_seconds": float(np.percentile(lat, 95)) if lat else None,
        "mean_step_seconds": float(np.mean(lat)) if lat else None,
        "median_encrypt_seconds": _median([r.encrypt_seconds for r in ok]),
        "median_network_seconds": _median([r.network_seconds for r in ok]),
        "median_server_seconds": _median([r.server_seconds for r in ok]),
        "median_decrypt_seconds": _median([r.decrypt_seconds for r in ok]),
        "max_action_diff": max(diffs) if diffs else None,
        "mean_action_diff": float(np.mean(diffs)) if diffs else None,
        "bytes_up_per_step": float(np.mean([r.bytes_up for r in ok])) if ok else None,
        "bytes_down_per_step": float(np.mean([r.bytes_down for r in ok])) if ok else None,
        "key_upload_bytes": up.upload_bytes,
        "key_upload_seconds": up.upload_seconds,
        "keygen_seconds": up.keygen_seconds,
        "key_parts_bytes": up.parts,
        "per_episode": episodes,
        "per_step": [asdict(r) for r in records],
    }
