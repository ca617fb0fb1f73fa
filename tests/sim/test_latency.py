"""The time bookkeeping of latency-honest flight (`sim.latency`), with fixed fake delays."""

import numpy as np
import pytest

from ciphernav.sim.evaluation import evaluate_policy
from ciphernav.sim.latency import Drone, Latency, LatencyError, arrival_step, as_plan


def _fly(drone: Drone, steps: int, answer, seconds) -> list:
    """Run the per-step protocol; `answer(step)` is the plan a decision asked at `step` gets,
    `seconds(k)` decision k's latency. Returns the Command of every step."""
    flown = []
    for _ in range(steps):
        drone.deliver()
        if drone.wants_decision:
            plan = answer(drone.step)
            if plan is None:  # the drone asks, the answer never comes
                drone.fail(drone.send(), 1e9)
            else:
                drone.ask(plan, seconds(drone.decisions))
        flown.append(drone.command())
        drone.advance()
    return flown


def test_arrival_is_the_first_control_step_at_or_after_frame_time_plus_latency():
    assert arrival_step(5, 0.0, 0.1) == 5
    assert arrival_step(5, 0.3, 0.1) == 8          # exactly 3 periods, despite rounding
    assert arrival_step(5, 0.31, 0.1) == 9
    assert arrival_step(0, 2.0, 0.1) == 20


def test_zero_latency_is_lockstep_each_step_flies_its_own_answer():
    d = Drone(0.1)
    flown = _fly(d, 6, lambda s: np.array([s / 10, -s / 10]), lambda k: 0.0)
    assert [c.value[0] for c in flown] == pytest.approx([s / 10 for s in range(6)])
    assert all(c.plan_step == 0 for c in flown)
    assert d.figures() == {"decisions": 6, "dropped_plans": 0, "late_plans": 0,
                           "held_steps": 0, "steps": 6}


def test_fixed_delay_applies_each_answer_at_the_right_step_and_holds_meanwhile():
    # a one-command policy whose answer names the step it was asked at; delay 0.25 s
    d = Drone(0.1, catch_up=False)
    flown = _fly(d, 10, lambda s: np.array([float(s), 0.0]), lambda k: 0.25)
    # hover until the first answer (sent at 0) arrives at 0.25 s and flies from step 3; the
    # next is sent at 0.25 s with step 2's frames, arrives at 0.5 s (step 5); the one sent then
    # arrives at 0.75 s (step 8), and the next, sent at 0.75 s from step 7, by step 10
    assert [c.value[0] for c in flown] == [0, 0, 0, 0, 0, 2, 2, 2, 5, 5]
    assert [c.plan is None for c in flown[:3]] == [True] * 3
    assert d.decisions == 4 and d.late == 3            # every 1-command answer is late
    assert d.held_steps == 10                          # nothing flown as planned


def _asked(drone: Drone, steps: int, seconds: float) -> list:
    """The plans (of 20 zero commands) a drone asks over `steps` steps at a fixed latency."""
    plans = []
    for _ in range(steps):
        drone.deliver()
        if drone.wants_decision:
            plans.append(drone.ask(np.zeros((20, 2)), seconds))
        drone.command()
        drone.advance()
    return plans


def test_with_one_in_flight_the_next_decision_is_sent_the_moment_an_answer_arrives():
    # 0.35 s a decision: sent at 0, 0.35, 0.7, 1.05, 1.4, 1.75 s, each with the newest frame
    plans = _asked(Drone(0.1, catch_up=False), 18, 0.35)
    assert [(p.frame_step, round(p.sent_offset, 9), p.arrive_step) for p in plans] == [
        (0, 0.0, 4), (3, 0.05, 7), (7, 0.0, 11), (10, 0.05, 14), (14, 0.0, 18), (17, 0.05, 21)]


def test_an_answer_arriving_on_a_step_boundary_frees_its_place_at_that_step():
    plans = _asked(Drone(0.1, catch_up=False), 10, 0.3)
    assert [(p.frame_step, p.sent_offset) for p in plans] == [(0, 0.0), (3, 0.0), (6, 0.0),
                                                              (9, 0.0)]


def test_sending_without_a_free_place_is_refused():
    d = Drone(0.1)
    d.send()
    with pytest.raises(RuntimeError, match="wants_decision"):
        d.send()


def test_a_plan_is_flown_from_its_frame_time_and_the_next_plan_replaces_its_rest():
    # plans of 8 commands; command i of the plan asked at step s is s * 100 + i
    d = Drone(0.1, catch_up=False)
    flown = _fly(d, 9, lambda s: np.array([[s * 100 + i, 0.0] for i in range(8)]),
                 lambda k: 0.2)
    values = [int(c.value[0]) for c in flown]
    # steps 0,1 hover; plan 0 lands at 2 (its step 2), plan 1 (asked at 2) lands at 4 ...
    assert values == [0, 0, 2, 3, 202, 203, 402, 403, 602]
    assert [c.plan_step for c in flown[2:]] == [2, 3, 2, 3, 2, 3, 2]
    assert d.late == 0 and d.held_steps == 2


def test_hold_last_baseline_past_the_end_of_a_plan():
    d = Drone(0.1, catch_up=False)
    flown = _fly(d, 6, lambda s: np.array([[1.0, 0.5], [0.2, 0.1]]), lambda k: 0.0 if k == 0
                 else 10.0)
    assert [tuple(c.value) for c in flown] == [(1.0, 0.5), (0.2, 0.1)] + [(0.2, 0.1)] * 4
    assert [c.plan_step for c in flown] == [0, 1, None, None, None, None]


def test_an_answer_older_than_the_plan_in_force_is_dropped_and_counted():
    d = Drone(0.1, in_flight=2, catch_up=False)
    # decision 0 (frame 0) is slow, decision 1 (frame 1) fast: 1 lands first, 0 is stale
    flown = _fly(d, 12, lambda s: np.array([[float(s), 0.0]] * 20),
                 lambda k: {0: 0.8, 1: 0.2}.get(k, 5.0))
    assert d.dropped == 1
    assert all(c.plan is None or c.plan.frame_step != 0 for c in flown)
    assert flown[3].plan is not None and flown[3].plan.frame_step == 1


def test_several_decisions_in_flight_are_asked_at_consecutive_steps():
    d = Drone(0.1, in_flight=3, catch_up=False)
    _fly(d, 3, lambda s: np.zeros(2), lambda k: 10.0)
    assert [p.frame_step for p in d.pending] == [0, 1, 2]


def test_a_sent_decision_counts_in_flight_until_its_answer_lands_by_its_own_frame():
    d = Drone(0.1, in_flight=2, catch_up=False)
    first = d.send()
    assert d.wants_decision is False  # one decision a step
    d.advance()
    second = d.send()
    d.advance()
    assert d.wants_decision is False and d.pending == []  # two computed, none answered yet
    # the second answers first, 0.15 s after its frame at step 1: it lands at step 3
    plan = d.answer(second, np.array([[0.5, 0.0]] * 5), 0.15)
    assert (plan.frame_step, plan.arrive_step, plan.decision) == (1, 3, 1)
    assert d.pending == [plan] and d.wants_decision  # it arrives at 0.25 s, within step 2
    d.advance()
    d.deliver()
    assert d.current is plan and d.wants_decision
    d.fail(first, 0.25)  # the first brings nothing (by step 3): the plan in force flies on
    assert d.current is plan and d.decisions == 2 and d.wants_decision
    assert d.command().plan_step == 2


def test_catch_up_makes_the_commands_add_up_to_the_plan_over_twice_its_delay():
    # a plan of 10 x (0.4, -0.2) asked at step 0 lands at step 3 after hovering 3 steps: the gap
    # 3 x (0.4, -0.2) is closed over the next 3 steps, then the plan flies as it is
    d = Drone(0.1, catch_up=True)
    flown = _fly(d, 8, lambda s: np.array([[0.4, -0.2]] * 10) if s == 0 else None,
                 lambda k: 0.3 if k == 0 else 100.0)
    values = np.array([c.value for c in flown])
    np.testing.assert_allclose(values[:3], 0.0)
    np.testing.assert_allclose(values[3:6], [[0.8, -0.4]] * 3)
    np.testing.assert_allclose(values[6:], [[0.4, -0.2]] * 2)
    np.testing.assert_allclose(values[:6].sum(axis=0), [6 * 0.4, 6 * -0.2])
    assert [c.plan_step for c in flown[3:]] == [3, 4, 5, 6, 7]
    assert [c.catching_up for c in flown] == [False] * 3 + [True] * 3 + [False] * 2


def test_catch_up_is_clipped_to_the_command_range_and_remaining_shows_it():
    d = Drone(0.1, catch_up=True)
    _fly(d, 5, lambda s: np.array([[0.9, 0.0]] * 10) if s == 0 else None,
         lambda k: 0.4 if k == 0 else 100.0)
    # landed at step 4 after 4 hover steps: 0.9 + 0.9 clips to 1; one step of it flown
    rest = d.remaining()
    np.testing.assert_allclose(rest[:3, 0], 1.0)
    np.testing.assert_allclose(rest[3:, 0], 0.9)
    assert len(rest) == 10 - 5


def test_catch_up_corrects_against_the_previous_plan_and_not_in_lockstep():
    lock = Drone(0.1, catch_up=True)
    flown = _fly(lock, 4, lambda s: np.array([[0.1 * s, 0.0]] * 4), lambda k: 0.0)
    np.testing.assert_allclose([c.value[0] for c in flown], [0.0, 0.1, 0.2, 0.3])
    # plan 0 (all 0.2) lands at step 2 after 2 hover steps: 0.2 + 0.4 / 2 twice. Plan 1 (asked
    # at 2, all 0.5) lands at 4 and closes the 2 x (0.5 - 0.4) it could not fly: 0.6 twice,
    # so that steps 2-5 add up to plan 1's 4 x 0.5; then 0.5
    d = Drone(0.1, catch_up=True)
    plans = {0: 0.2, 2: 0.5}
    flown = _fly(d, 7, lambda s: np.array([[plans.get(s, 0.0), 0.0]] * 10),
                 lambda k: 0.2 if k < 2 else 100.0)
    np.testing.assert_allclose([c.value[0] for c in flown], [0, 0, 0.4, 0.4, 0.6, 0.6, 0.5])


@pytest.mark.parametrize("text", ["-1", "nan", "inf", "fast", ""])
def test_a_negative_or_non_numeric_latency_is_refused(text):
    with pytest.raises(LatencyError, match="latency"):
        Latency.parse(text)


def test_latency_parses_measured_and_seconds():
    assert Latency.parse("measured").measured
    assert Latency.parse("0.5").of(1.7) == 0.5
    assert Latency.parse("measured").of(1.7) == 1.7


def test_a_plan_must_be_pairs_of_commands():
    assert as_plan(np.arange(6)).shape == (3, 2)
    with pytest.raises(ValueError, match="plan"):
        as_plan(np.arange(5))


def test_evaluation_under_latency_holds_commands_between_answers():
    seen = []

    def policy(obs):
        seen.append(len(obs))
        return np.zeros((len(obs), 2), np.float32)

    lockstep = evaluate_policy(policy, episodes=2, seed=3)
    calls_lockstep = len(seen)
    late = evaluate_policy(policy, episodes=2, seed=3, latency=Latency(1.0))
    assert late["mean_steps"] == lockstep["mean_steps"]       # flying straight either way
    assert late["decisions"] <= lockstep["decisions"] / 10 + 2
    assert len(seen) - calls_lockstep < calls_lockstep / 5
    assert late["held_steps"] == 2 * late["mean_steps"]


def test_plaintext_evaluation_refuses_a_measured_latency():
    with pytest.raises(LatencyError, match="measured"):
        evaluate_policy(lambda o: np.zeros((len(o), 2)), episodes=1, latency=Latency(None))
