"""Latency-honest flight: the world keeps moving while a decision is computed.

## Time
The control period is the world's `dt` (0.1 s, also the camera's period). Control step `s`
covers simulated time `[s dt, (s + 1) dt)`. Decision k is sent at time `t_k = s_k dt + o_k`
(`0 <= o_k < dt`) with the observation the camera holds then: its last `stack` frames, the
newest taken at step `s_k`. Its answer is a *plan*: `P >= 1` commands for the steps
`s_k, s_k + 1, ..., s_k + P - 1`, counted from the time of the frame it came from. A policy
that makes no plans answers `P = 1`.

The answer arrives `L_k` seconds after it was sent (`L_k` fixed for studies, or what the
decision measured end to end: encrypt, upload, server, download, decrypt) and is applied from
the first control step at or after `t_k + L_k`:

    r_k = s_k + ceil((o_k + L_k) / dt)

From step `r_k` on the drone flies command `s - s_k` of the plan at step `s`; past the plan's
end it holds the plan's last command (for `P = 1` that is the baseline "hold the last
command"). A newer plan replaces the rest of the one in force. Until the first answer arrives
the drone holds `initial` (hover: zero lateral and vertical velocity). `L = 0` is lockstep
flight: the answer to step s's observation flies at step s.

## Catching up with a plan (`catch_up`)
A plan applied at `r_k > s_k` could not fly its first `m = r_k - s_k` commands: the drone flew
others `f_s` then (the plan before it, or a held command). So it is off the path the plan
predicts by what those steps commanded differently,

    gap = sum_{s = s_k}^{r_k - 1} (plan[s - s_k] - f_s)       (command x dt units)

and it closes the gap over the next `m` steps, flying `plan[s - s_k] + gap / m` there
(clipped to the command range [-1, 1], so a large gap is only partly closed). Over
`[s_k, r_k + m)` its commands then add up to the plan's: for a drone whose velocity follows the
command (the built-in world; a first-order lag delays both alike) it is back on the plan's path
when the correction ends, and flies the rest of the plan from there. It needs nothing but the
commands the drone itself flew. A plan past its own end (`late`) counts its last command for
the steps it has not. With `catch_up=False` (the `Drone` default) the plan's commands fly as
they are; each world says which it flies (`sim.evaluation.EnvFactory.catch_up`): on in the
built-in world, off where a flight controller's own dynamics make the commanded displacement a
poor guide to the flown one (PyFlyt; AirSim, unmeasured).

## Decisions in flight
At most `in_flight` decisions are outstanding (1 by default). A decision is outstanding from
the time it is sent until its answer arrives (or it fails). The next observation is sent as
soon as a place frees: at the start of a step (`o = 0`) when fewer than `in_flight` are
outstanding then, or the moment an answer arrives within the step, `o = t_arrival - s dt`
(the camera's newest frame is then the step's own; the answer that freed the place is applied
from the next step). So with one in flight and a fixed latency L the drone decides every L
seconds, not every `ceil(L / dt)` steps; an answer arriving exactly on a step boundary frees
its place at that step (`o = 0`). With more in flight, a new observation is sent at every
step while a place is free. Whether a decision's latency is known when it is sent (`ask`,
fixed latencies) or only once it answers (`send`, then `answer`: an encrypted flight
measuring it) makes no difference to when it lands.

## Stale and late answers
A plan answering an observation older than the one of the plan in force is dropped and
counted (`dropped`), never applied; it can happen with several decisions in flight. A plan
that arrives after its own last step (`ceil((o + L) / dt) >= P`) is `late`: it is applied, but only
its last command is flown. `held_steps` counts the steps flown on a held command (before the
first answer, or past the end of the plan in force).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

COMMAND_SIZE = 2
HOVER = np.zeros(COMMAND_SIZE)
#: The latencies a latency sweep flies by default (seconds per decision).
DEFAULT_LATENCIES = (0.0, 0.25, 0.5, 1.0, 2.0, 3.0)
#: Rounding guard: a latency of exactly k control periods arrives at step k, not k + 1.
_EPS = 1e-9


class LatencyError(ValueError):
    """A latency that is not a duration (negative, not a number, or not 'measured')."""


@dataclass(frozen=True)
class Latency:
    """How long each decision takes to arrive: `seconds` fixed, or None for measured."""

    seconds: float | None = 0.0

    def __post_init__(self) -> None:
        if self.seconds is not None and not (math.isfinite(self.seconds) and self.seconds >= 0):
            raise LatencyError(f"latency must be a finite number of seconds >= 0, got "
                               f"{self.seconds!r}")

    @classmethod
    def parse(cls, text: str | float) -> Latency:
        """'measured', or seconds as a number >= 0 ('0' is lockstep flight)."""
        if isinstance(text, str) and text.strip().lower() == "measured":
            return cls(None)
        try:
            seconds = float(text)
        except (TypeError, ValueError):
            raise LatencyError(f"latency must be 'measured' or a number of seconds >= 0, got "
                               f"{text!r}") from None
        return cls(seconds)

    @property
    def measured(self) -> bool:
        return self.seconds is None

    def of(self, measured_seconds: float | None) -> float:
        """The latency a decision is flown with: the fixed one, else what it measured."""
        if self.seconds is not None:
            return self.seconds
        if measured_seconds is None:
            raise LatencyError("latency is 'measured' but the decision measured nothing")
        return float(measured_seconds)

    def __str__(self) -> str:
        return "measured" if self.seconds is None else f"{self.seconds:g}"


def as_plan(values: np.ndarray) -> np.ndarray:
    """A model's output (2 P values: P commands of (lateral, vertical)) as a (P, 2) plan."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size == 0 or v.size % COMMAND_SIZE:
        raise ValueError(f"a plan is P x {COMMAND_SIZE} values, got {v.size}")
    return v.reshape(-1, COMMAND_SIZE)


def arrival_step(frame_step: int, seconds: float, dt: float) -> int:
    """The first control step at or after `frame_step * dt + seconds`."""
    return frame_step + max(0, math.ceil(seconds / dt - _EPS))


@dataclass(frozen=True, eq=False)
class Plan:
    """An answer: `commands` (P, 2) counted from `frame_step`, applied from `arrive_step`."""

    commands: np.ndarray
    frame_step: int
    arrive_step: int
    latency: float
    decision: int
    sent_offset: float = 0.0

    @property
    def arrive_seconds(self) -> float:
        """When it arrives, in seconds after its frame's step began (`o + L`)."""
        return self.sent_offset + self.latency

    @property
    def late(self) -> bool:
        return self.arrive_step - self.frame_step >= len(self.commands)


@dataclass(frozen=True, eq=False)
class Command:
    """What the drone flies at one step and where it came from (`plan_step` None: held;
    `catching_up`: the value carries a catch-up correction)."""

    value: np.ndarray
    plan: Plan | None
    plan_step: int | None
    catching_up: bool = False


@dataclass
class Drone:
    """One drone's plan bookkeeping over one episode (see the module docstring).

    Per step: `deliver()` the answers due, `ask(...)` while `wants_decision`, then
    `command()` and `advance()` after flying it. A drone whose answers are computed while it
    flies (`serve.drone.flight`) splits `ask` into `send()` at the step of the observation and
    `answer(...)` (or `fail(...)`) once the latency is known.
    """

    dt: float
    in_flight: int = 1
    initial: np.ndarray = field(default_factory=lambda: HOVER.copy())
    step: int = 0
    current: Plan | None = None
    pending: list[Plan] = field(default_factory=list)
    decisions: int = 0
    dropped: int = 0
    late: int = 0
    held_steps: int = 0
    catch_up: bool = False
    _asked_at: int = -1
    _busy_until: int = 0
    _sent: dict[int, tuple[int, float]] = field(default_factory=dict)  # ticket -> (step, o)
    _flown: dict[int, np.ndarray] = field(default_factory=dict)
    _fix: np.ndarray = field(default_factory=lambda: HOVER.copy())
    _fix_until: int = 0

    def __post_init__(self) -> None:
        if self.in_flight < 1:
            raise ValueError(f"in_flight must be >= 1, got {self.in_flight}")
        if self.dt <= 0:
            raise ValueError(f"dt must be positive, got {self.dt}")

    @property
    def wants_decision(self) -> bool:
        """A place for another decision frees within this step, and none was asked at it."""
        return (self._send_offset() is not None and self._asked_at != self.step
                and self.step >= self._busy_until)

    def _send_offset(self) -> float | None:
        """Seconds into this step at which a place in flight is free (None: not in this step;
        module docstring): 0 if one is free now, else when enough answers due have arrived."""
        need = len(self.pending) + len(self._sent) - self.in_flight + 1
        if need <= 0:
            return 0.0
        within = sorted(p.arrive_seconds - (self.step - p.frame_step) * self.dt
                        for p in self.pending if p.arrive_step == self.step + 1)
        if len(within) < need or within[need - 1] >= self.dt - _EPS:
            return None
        return max(0.0, within[need - 1])

    def send(self) -> int:
        """Ask a decision on this step's observation whose answer is not known yet (it is
        being computed); it counts as in flight until `answer` or `fail`. Returns its ticket."""
        offset = self._send_offset()
        if offset is None:
            raise RuntimeError("no place in flight frees at this step: ask only while "
                               "`wants_decision`")
        ticket = self.decisions
        self.decisions += 1
        self._asked_at = self.step
        self._sent[ticket] = (self.step, offset)
        return ticket

    def sent_offset(self, ticket: int) -> float:
        """Seconds into its step at which unanswered decision `ticket` was sent (`o`)."""
        return self._sent[ticket][1]

    def answer(self, ticket: int, values: np.ndarray, seconds: float) -> Plan:
        """The answer to decision `ticket` arrived `seconds` after its observation was sent."""
        frame, offset = self._sent.pop(ticket)
        plan = Plan(as_plan(values), frame, arrival_step(frame, offset + seconds, self.dt),
                    float(seconds), ticket, offset)
        self.pending.append(plan)
        self.deliver()
        return plan

    def fail(self, ticket: int, seconds: float) -> None:
        """Decision `ticket` brought no answer (it failed after `seconds`): no new one is
        asked before then, and the plan in force flies on."""
        frame, offset = self._sent.pop(ticket)
        self._busy_until = max(self._busy_until,
                               arrival_step(frame, offset + seconds, self.dt))

    def ask(self, values: np.ndarray, seconds: float) -> Plan:
        """Record the answer to this step's observation, arriving `seconds` later."""
        return self.answer(self.send(), values, seconds)

    def deliver(self) -> None:
        """Apply the answers that have arrived by this step, in order of arrival."""
        due = sorted((p for p in self.pending if p.arrive_step <= self.step),
                     key=lambda p: (p.arrive_step, p.decision))
        for plan in due:
            self.pending.remove(plan)
            if self.current is not None and plan.frame_step < self.current.frame_step:
                self.dropped += 1
                continue
            self.late += plan.late
            self.current = plan
            self._catch_up(plan)

    def _catch_up(self, plan: Plan) -> None:
        """The correction that brings the drone back onto `plan`'s path (module docstring)."""
        m = self.step - plan.frame_step
        self._flown = {s: c for s, c in self._flown.items() if s >= plan.frame_step}
        if not self.catch_up or m <= 0:
            self._fix_until = 0
            return
        last = len(plan.commands) - 1
        gap = sum(plan.commands[min(s - plan.frame_step, last)] - self._flown[s]
                  for s in range(plan.frame_step, self.step))
        self._fix = np.asarray(gap, dtype=np.float64) / m
        self._fix_until = self.step + m

    def command(self) -> Command:
        """The command for this step (call it once per step: the drone remembers it)."""
        plan = self.current
        if plan is None:
            self.held_steps += 1
            cmd = Command(self.initial.copy(), None, None)
        else:
            i = self.step - plan.frame_step
            held = i >= len(plan.commands)
            self.held_steps += held
            cmd = Command(self._planned(self.step), plan, None if held else i,
                          self.step < self._fix_until)
        if self.catch_up:
            self._flown[self.step] = cmd.value.copy()
        return cmd

    def _planned(self, step: int) -> np.ndarray:
        """What the plan in force flies at `step`, with the catch-up correction."""
        plan = self.current
        assert plan is not None
        value = plan.commands[min(step - plan.frame_step, len(plan.commands) - 1)].copy()
        if step < self._fix_until:
            value = np.clip(value + self._fix, -1.0, 1.0)
        return value

    def advance(self) -> None:
        self.step += 1

    def upcoming(self, count: int) -> np.ndarray:
        """(count, 2): what the drone flies over its next `count` steps if no answer lands: the
        plan in force with its catch-up, then its last command held (`initial` before any)."""
        if self.current is None:
            return np.repeat(self.initial[None], count, axis=0)
        return np.array([self._planned(s) for s in range(self.step, self.step + count)]
                        ).reshape(count, COMMAND_SIZE)

    def remaining(self) -> np.ndarray:
        """`upcoming` to the end of the plan in force ((0, 2) when none or past its end)."""
        if self.current is None:
            return np.zeros((0, COMMAND_SIZE))
        end = self.current.frame_step + len(self.current.commands)
        return self.upcoming(max(0, end - self.step))

    def figures(self) -> dict[str, int]:
        return {"decisions": self.decisions, "dropped_plans": self.dropped,
                "late_plans": self.late, "held_steps": self.held_steps, "steps": self.step}
