import dataclasses

import numpy as np
import pytest

from ciphernav.sim.evaluation import (
    BUILTIN,
    EVAL_SEED_BASE,
    evaluate_policy,
    evaluation_seed,
    straight_policy,
)


def test_evaluation_seeds_are_disjoint_from_training_seeds():
    assert evaluation_seed(0, 0) == EVAL_SEED_BASE
    assert evaluation_seed(2, 5) > evaluation_seed(1, 999)


def test_evaluate_reports_the_expected_keys_and_ranges():
    r = evaluate_policy(lambda o: np.zeros((len(o), 2), np.float32), episodes=3, seed=1)
    assert set(r) == {"episodes", "success_rate", "collision_rate", "mean_return", "mean_steps",
                      "latency_seconds", "in_flight", "catch_up", "decisions", "dropped_plans",
                      "late_plans", "held_steps"}
    assert r["decisions"] == 3 * r["mean_steps"] and r["held_steps"] == 0
    assert r["episodes"] == 3 and 0 <= r["success_rate"] <= 1


def test_policy_with_wrong_output_shape_is_refused():
    with pytest.raises(ValueError, match="policy returned"):
        evaluate_policy(lambda o: np.zeros((len(o), 3)), episodes=2)


def test_record_frames_keeps_every_kth_step_of_each_world():
    from ciphernav.sim.evaluation import record_frames

    frames = record_frames(lambda o: np.zeros((len(o), 2), np.float32), [5, 6], every=10)
    assert frames.dtype == np.uint8 and frames.shape[1:] == (1, 50, 150)
    assert 2 <= len(frames) <= 2 * 40


def test_each_world_says_whether_its_drones_catch_up_and_a_choice_overrides_it():
    never = dataclasses.replace(BUILTIN, name="no catch-up", catch_up=False)
    assert evaluate_policy(straight_policy, 1, seed=1)["catch_up"] is True
    assert evaluate_policy(straight_policy, 1, seed=1, catch_up=False)["catch_up"] is False
    assert evaluate_policy(straight_policy, 1, seed=1, world=never)["catch_up"] is False
    assert evaluate_policy(straight_policy, 1, seed=1, world=never, catch_up=True)["catch_up"]
