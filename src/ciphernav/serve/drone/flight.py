"""Encrypted flights: the drone flies a world (the built-in one, or another `EnvFactory` such as
PyFlyt's) with every decision computed on the server, in a world that keeps moving while it
waits (`sim.latency`).

With `latency` measured (the default) simulated time advances by what each decision measured
end to end (encrypt, upload, server, download, decrypt): the drone sends the camera's frames
(the newest of step s_k) at t_k, keeps flying the commands it has, and applies the answer from
the first step at or after t_k + L_k; the next decision is sent when the answer arrives. A
fixed latency (seconds) does the same with every L_k set to it; 0 is lockstep flight (the
world waits). A model whose output is a plan of K commands flies it from
the time of its frame; a one-action model holds its last command.

Each decision is computed on a worker thread. With one in flight the drone waits for it, then
flies the steps it took. With N sessions of the same model (`fly --in-flight N`) N decisions
are in flight at once, a new observation at every step while fewer are outstanding
(`sim.latency`); each session answers one decision at a time, so its sequence numbers stay in
order, and the server must allow N sessions per drone. The world then steps in time with the
wall clock while answers are awaited (step s_k + j no earlier than j dt after decision k's
frames were sent), so each answer lands at the step its measured latency says. There the drone
looks for answers once per step, so a place in flight frees within a step (and the next
observation goes out at that moment, `sim.latency`) only for an answer already in by then; one
that comes in while the world steps frees its place at the next step.

Per decision it records (`StepRecord`) the step and the offset into it at which the decision
was sent, the step its answer was applied from, the latency split, the bytes each way and how
far the decrypted plan is from the same Program's plaintext plan (`fhe.plain`, computed here
on the drone). Each world is also flown with the plaintext Program alone, in lockstep and at
the episode's median latency, so the flight's success is compared with the same model's in
plaintext on the same worlds. When a decision fails (server gone, a response that fails its
MAC, a refusal) the drone keeps flying what it has (holding its last command past the plan's
end), records the fault with the time the attempt took, and asks again; it never crashes
mid-air.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from concurrent.futures import wait as futures_wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Protocol, cast

import imageio.v2 as imageio
import numpy as np

from ciphernav.config import SimConfig
from ciphernav.fhe import plain
from ciphernav.serve.drone.client import (
    DroneSession,
    IntegrityError,
    ServerUnavailable,
    StepResult,
    encode_observation,
)
from ciphernav.serve.wire.errors import ServeError
from ciphernav.sim.evaluation import BUILTIN, EnvFactory, evaluate_policy, evaluation_seed
from ciphernav.sim.latency import COMMAND_SIZE, Command, Drone, Latency, arrival_step, as_plan
from ciphernav.sim.render import labelled


class FlownWorld(Protocol):
    """What an encrypted flight needs of a world beyond gymnasium's API (ObstacleNav-v0 and
    PyFlytNav-v0 have it): its settings, the path a plan predicts, the labelled view."""

    cfg: SimConfig

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]: ...

    def step(self, action: np.ndarray
             ) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]: ...

    def predict_path(self, commands: np.ndarray) -> np.ndarray: ...

    def render(self, plan_path: np.ndarray | None = None) -> np.ndarray | None: ...

    def close(self) -> None: ...


@dataclass
class StepRecord:
    """One decision of a flight: the plan it answered with and what it cost."""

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
    latency_seconds: float | None = None
    arrive_step: int | None = None
    sent_offset: float = 0.0  # seconds into `step` at which it was sent (`sim.latency`)


def _known(xs: Sequence[float | None]) -> list[float]:
    """The values that were measured (a failed decision measures no split)."""
    return [x for x in xs if x is not None]


def _median(xs: Sequence[float | None]) -> float | None:
    known = _known(xs)
    return float(np.median(known)) if known else None


def plain_action(program: Any, obs: np.ndarray) -> np.ndarray:
    """The plaintext Program's output (an action, or a plan of commands) on one observation
    (`fhe.plain`, range warnings muted: a flight is not where calibration is judged)."""
    x = encode_observation(obs, program.input_shape)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.asarray(plain.run(program, x).output, float).reshape(-1)


@dataclass(frozen=True)
class _Outcome:
    """One encrypted attempt: its result, or the fault and how long the attempt took."""

    result: StepResult | None
    fault: str | None
    seconds: float


def _attempt(session: DroneSession, obs: np.ndarray) -> _Outcome:
    """One encrypted decision (on a worker thread while the drone flies on)."""
    t0 = time.perf_counter()
    try:
        r = session.act(obs)
    except (ServerUnavailable, IntegrityError, ServeError) as exc:
        return _Outcome(None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0)
    return _Outcome(r, None, r.step_seconds)


def _record(outcome: _Outcome, program: Any, obs: np.ndarray, episode: int, step: int
            ) -> StepRecord:
    """The decision's record, checked against the plaintext Program on the same frames."""
    reference = plain_action(program, obs)
    r = outcome.result
    if r is None:
        return StepRecord(episode, step, [], reference.tolist(), None, outcome.seconds, None,
                          None, None, None, 0, 0, outcome.fault)
    action = r.action.reshape(-1)
    return StepRecord(episode, step, action.tolist(), reference.tolist(),
                      float(np.max(np.abs(action - reference))), r.step_seconds,
                      r.encrypt_seconds, r.network_seconds, r.server_seconds, r.decrypt_seconds,
                      r.bytes_up, r.bytes_down)


def decide(session: DroneSession, obs: np.ndarray, episode: int, step: int) -> StepRecord:
    """One encrypted decision on `obs`, checked against the plaintext Program. A refused or
    tampered answer becomes the record's `fault` with no action: the flight goes on with the
    commands it already has."""
    return _record(_attempt(session, obs), session.program, obs, episode, step)


def program_policy(program: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The plaintext Program as a batch policy (plans clipped to the command bounds)."""
    return lambda obs: np.stack([np.clip(plain_action(program, o), -1.0, 1.0) for o in obs])


def fly_plain(program: Any, seed: int, episode: int, sim: SimConfig | None = None,
              latency: float = 0.0, world: EnvFactory = BUILTIN, catch_up: bool | None = None,
              in_flight: int = 1) -> dict[str, Any]:
    """Evaluation episode `episode` of seed `seed` of `world` with every decision from the
    plaintext Program (`fhe.plain`), at a fixed `latency` (0: lockstep)."""
    r = evaluate_policy(program_policy(program), 1, seed, sim, latency=Latency(latency),
                        first_episode=episode, world=world, catch_up=catch_up,
                        in_flight=in_flight)
    return {"success": r["success_rate"] == 1.0, "steps": int(r["mean_steps"])}


@dataclass
class _Episode:
    """The live state of one encrypted episode."""

    env: FlownWorld
    drone: Drone
    records: list[StepRecord]
    frames: list[np.ndarray] | None


def _label(ep: _Episode, cmd: Command, plan_steps: int) -> list[str]:
    dt = ep.env.cfg.dt
    head = f"simulated time {ep.drone.step * dt:.1f} s"
    if cmd.plan is None:
        return [head, "no answer yet", "hovering"]
    lat = f"decision {cmd.plan.decision + 1} (frame at {cmd.plan.frame_step * dt:.1f} s), " \
          f"latency {cmd.plan.latency:.2f} s"
    if cmd.plan_step is None:
        src = "holding the last command (plan ran out)"
    elif plan_steps > 1:
        src = f"encrypted plan, step {cmd.plan_step + 1}/{plan_steps}"
    else:
        src = "encrypted action"
    return [head, lat, src + (", catching up" if cmd.catching_up else "")]


#: How long past an answer's due time the drone still looks for it before flying the next
#: step without it: the hand-over from the worker thread that measured it, never the latency.
_NOTICE_SLACK = 0.02


@dataclass
class _Asked:
    """A decision being computed: the drone flies on while `lane` (a session answering one
    decision at a time) works on it."""

    ticket: int
    step: int
    sent_offset: float  # seconds into `step` at which it counts as sent (`sim.latency`)
    obs: np.ndarray
    lane: DroneSession
    sent: float
    future: Future[_Outcome]


def _send(ep: _Episode, lanes: Sequence[DroneSession], asked: list[_Asked],
          pool: ThreadPoolExecutor, obs: np.ndarray) -> _Asked:
    """Send this step's frames to a free lane (`Drone.wants_decision` leaves one free)."""
    busy = {id(a.lane) for a in asked}
    lane = next(lane for lane in lanes if id(lane) not in busy)
    frames = obs.copy()  # the world's next step must not change what is being computed
    ticket = ep.drone.send()
    return _Asked(ticket, ep.drone.step, ep.drone.sent_offset(ticket), frames, lane,
                  time.monotonic(), pool.submit(_attempt, lane, frames))


def _wait_seconds(a: _Asked, latency: Latency, step: int, dt: float, paced: bool
                  ) -> float | None:
    """How long to wait for `a` before flying `step` without it (None: until it answers).
    With one decision in flight (not `paced`) nothing else can happen before it lands, so the
    drone waits for it and then flies the steps it took, which keeps its own flying off the
    cores the answer is computed on. Otherwise a fixed latency says when the answer is due
    (the world waits for the compute if it is slower), and a measured one is due by `step`
    only if it answers within (step - a.step) dt - a.sent_offset of being sent."""
    if not paced:
        return None
    if latency.seconds is not None:
        return None if arrival_step(a.step, a.sent_offset + latency.seconds, dt) <= step else 0.0
    if step == a.step:
        return 0.0
    due = a.sent + (step - a.step) * dt - a.sent_offset + _NOTICE_SLACK
    return max(0.0, due - time.monotonic())


def _register(ep: _Episode, a: _Asked, e: int, latency: Latency,
              on_step: Callable[[StepRecord], None] | None) -> None:
    """Hand the drone `a`'s answer (or its fault) with the latency it measured."""
    rec = _record(a.future.result(), a.lane.program, a.obs, e, a.step)
    seconds = latency.of(rec.step_seconds)
    if rec.fault is None:
        plan = ep.drone.answer(a.ticket, np.clip(rec.action, -1.0, 1.0), seconds)
        rec.arrive_step = plan.arrive_step
    else:
        ep.drone.fail(a.ticket, seconds)
    rec.latency_seconds = seconds
    rec.sent_offset = a.sent_offset
    ep.records.append(rec)
    if on_step is not None:
        on_step(rec)


def _settle(ep: _Episode, asked: list[_Asked], e: int, latency: Latency,
            on_step: Callable[[StepRecord], None] | None, final: bool = False) -> None:
    """Wait for the answers due by this step and hand over every answer that has come
    (`final`: all of them, at the end of an episode)."""
    for a in list(asked):
        wait = None if final else _wait_seconds(a, latency, ep.drone.step, ep.env.cfg.dt,
                                                ep.drone.in_flight > 1)
        if wait != 0.0:
            futures_wait([a.future], timeout=wait)
        if a.future.done():
            asked.remove(a)
            _register(ep, a, e, latency, on_step)


def _fly_episode(lanes: Sequence[DroneSession], pool: ThreadPoolExecutor, e: int, seed: int,
                 sim: SimConfig | None, latency: Latency, record_gif: bool,
                 deadline: float | None, on_step: Callable[[StepRecord], None] | None,
                 world: EnvFactory, catch_up: bool) -> tuple[_Episode, dict, bool]:
    env = cast(FlownWorld, world.make(sim, render_mode="rgb_array" if record_gif else None))
    ep = _Episode(env, Drone(env.cfg.dt, in_flight=len(lanes), catch_up=catch_up), [],
                  [] if record_gif else None)
    plan_steps = int(np.prod(lanes[0].program.shapes()[-1])) // COMMAND_SIZE
    asked: list[_Asked] = []
    obs, info = env.reset(seed=evaluation_seed(seed, e))
    total, done, stopped = 0.0, False, False
    while not done:
        if deadline is not None and time.monotonic() > deadline:
            stopped = True
            break
        _settle(ep, asked, e, latency, on_step)
        ep.drone.deliver()
        if ep.drone.wants_decision:
            asked.append(_send(ep, lanes, asked, pool, obs))
            _settle(ep, asked, e, latency, on_step)
        cmd = ep.drone.command()
        if ep.frames is not None:
            frame = env.render(env.predict_path(ep.drone.remaining()))
            assert frame is not None  # the GIF's episode renders (render_mode rgb_array)
            ep.frames.append(labelled(frame, _label(ep, cmd, plan_steps)))
        obs, reward, term, trunc, info = env.step(np.clip(cmd.value, -1.0, 1.0))
        ep.drone.advance()
        total += reward
        done = term or trunc
    _settle(ep, asked, e, latency, on_step, final=True)  # answers the episode did not need
    env.close()
    return ep, {**info, "return": total}, stopped


def fly(session: DroneSession | Sequence[DroneSession], episodes: int, seed: int = 0,
        sim: SimConfig | None = None, gif: Path | None = None,
        on_step: Callable[[StepRecord], None] | None = None,
        time_budget: float | None = None,
        on_episode: Callable[[dict[str, Any]], None] | None = None,
        latency: Latency | None = None, world: EnvFactory = BUILTIN,
        catch_up: bool | None = None) -> dict[str, Any]:
    """Fly `episodes` evaluation worlds of `world` encrypted; the figures (JSON-ready).

    Each decision is computed on a worker thread (the module docstring says how the world
    moves meanwhile). `session` is one session, or N sessions of the same model for N
    decisions in flight (`sim.latency`: a new observation at every step while fewer than N
    are outstanding; each session answers one at a time). `latency` defaults to measured;
    a plan that arrives late is caught up with where `world.catches_up(catch_up)`. `gif`
    records the first episode (camera view beside the top-down map with the plan's predicted
    path, each frame labelled). With `time_budget` (seconds of wall time for the whole
    flight) an episode still flying when it runs out is stopped and marked
    `stopped_by_time_budget` (not a success).
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    lanes = [session] if isinstance(session, DroneSession) else list(session)
    if not lanes or len({lane.description["digest"] for lane in lanes}) > 1:
        raise ValueError("fly needs one session, or several of the same model (one per "
                         "decision in flight)")
    latency = latency or Latency(None)
    catch_up = world.catches_up(catch_up)
    out_shape = tuple(lanes[0].program.shapes()[-1])
    as_plan(np.zeros(int(np.prod(out_shape))))  # a model output that is no plan: refused here
    start = time.monotonic()
    deadline = start + time_budget if time_budget is not None else None
    records: list[StepRecord] = []
    summaries: list[dict[str, Any]] = []
    frames: list[np.ndarray] = []
    with ThreadPoolExecutor(len(lanes), thread_name_prefix="decision") as pool:
        for e in range(episodes):
            ep, info, stopped = _fly_episode(lanes, pool, e, seed, sim, latency,
                                             gif is not None and e == 0, deadline, on_step,
                                             world, catch_up)
            records += ep.records
            frames += ep.frames or []
            summaries.append(_episode_summary(lanes[0].program, ep, info, stopped, e, seed,
                                              sim, world))
            if on_episode is not None:
                on_episode(summaries[-1])
    if gif is not None:
        gif.parent.mkdir(parents=True, exist_ok=True)
        imageio.mimsave(gif, [np.asarray(f) for f in frames], duration=0.1, loop=0)
    result = summarise(lanes, summaries, records, seed)
    return {**result, "world": world.name, "latency": str(latency), "catch_up": catch_up,
            "in_flight": len(lanes), "plan_steps": int(np.prod(out_shape)) // COMMAND_SIZE,
            "wall_seconds": time.monotonic() - start}


def _episode_summary(program: Any, ep: _Episode, info: dict[str, Any], stopped: bool,
                     e: int, seed: int, sim: SimConfig | None, world: EnvFactory
                     ) -> dict[str, Any]:
    ok = [s for s in ep.records if s.fault is None]
    median_latency = _median([s.latency_seconds for s in ok])
    lockstep = fly_plain(program, seed, e, sim, world=world)
    delayed = fly_plain(program, seed, e, sim, median_latency or 0.0, world,
                        ep.drone.catch_up, ep.drone.in_flight)
    return {
        "episode": e, "world_seed": evaluation_seed(seed, e), "steps": ep.drone.step,
        "decisions": len(ep.records), "sim_seconds": ep.drone.step * ep.env.cfg.dt,
        "success": bool(info["is_success"]) and not stopped,
        "stopped_by_time_budget": stopped, "collision": bool(info["collision"]),
        "out_of_corridor": bool(info["out_of_corridor"]), "distance": info["distance"],
        "return": info["return"], "faults": len(ep.records) - len(ok),
        "median_step_seconds": _median([s.step_seconds for s in ok]),
        "median_latency_seconds": median_latency,
        "max_action_diff": max(_known([s.action_diff for s in ok]), default=None),
        **{k: v for k, v in ep.drone.figures().items() if k not in ("steps", "decisions")},
        "plaintext_success": lockstep["success"], "plaintext_steps": lockstep["steps"],
        "plaintext_at_latency_success": delayed["success"],
    }


def summarise(lanes: Sequence[DroneSession], episodes: list[dict[str, Any]],
              records: list[StepRecord], seed: int) -> dict[str, Any]:
    """The flight's headline figures, per-episode summaries and every step (the key figures
    summed over the flight's sessions)."""
    session, uploads = lanes[0], [lane.upload for lane in lanes]
    ok = [r for r in records if r.fault is None]
    faults = [r for r in records if r.fault is not None]
    lat = _known([r.step_seconds for r in ok])
    diffs = _known([r.action_diff for r in ok])
    latencies = _known([r.latency_seconds for r in ok])
    success = float(np.mean([e["success"] for e in episodes]))
    plain_success = float(np.mean([e["plaintext_success"] for e in episodes]))
    held = sum(e["held_steps"] for e in episodes)
    return {
        "model": session.description["name"],
        "model_digest": session.description["digest"],
        "ckks": session.description["ckks"],
        "seed": seed,
        "episodes": len(episodes),
        "success_rate": success,
        "plaintext_success_rate": plain_success,
        "success_gap_vs_plaintext": plain_success - success,
        "steps": int(sum(e["steps"] for e in episodes)),
        "sim_seconds": float(sum(e["sim_seconds"] for e in episodes)),
        "decisions": len(records),
        "encrypted_decisions": len(ok),
        "dropped_plans": int(sum(e["dropped_plans"] for e in episodes)),
        "late_plans": int(sum(e["late_plans"] for e in episodes)),
        "held_steps": int(held),
        "plaintext_at_latency_success_rate": float(np.mean(
            [e["plaintext_at_latency_success"] for e in episodes])),
        "median_latency_seconds": _median([r.latency_seconds for r in ok]),
        "p95_latency_seconds": float(np.percentile(latencies, 95)) if latencies else None,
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
        "key_upload_bytes": sum(up.upload_bytes for up in uploads),
        "key_upload_seconds": sum(up.upload_seconds for up in uploads),
        "keygen_seconds": sum(up.keygen_seconds for up in uploads),
        "key_parts_bytes": uploads[0].parts,
        "per_episode": episodes,
        "per_step": [asdict(r) for r in records],
    }
