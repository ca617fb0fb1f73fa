import numpy as np
import pytest

from ciphernav.config import SimConfig
from ciphernav.sim.rules import step_reward, validated_action


def test_step_reward_adds_the_documented_terms():
    cfg = SimConfig()
    r = step_reward(cfg, 0.4, np.array([1.0, 0.0]), np.zeros(2), crashed=True, success=False)
    assert r == pytest.approx(cfg.progress_reward * 0.4 - cfg.jerk_penalty - cfg.collision_penalty)
    assert step_reward(cfg, 0.0, np.zeros(2), np.zeros(2), False, True) == cfg.goal_bonus


def test_action_is_clipped_and_bad_actions_are_refused():
    np.testing.assert_array_equal(validated_action([2.0, -3.0]), [1.0, -1.0])
    with pytest.raises(ValueError, match="finite"):
        validated_action([np.nan, 0.0])
