"""The delayed world as a decision process (`sim.delayed`) against evaluate_policy's flight."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from ciphernav.config import SimConfig
from ciphernav.sim.delayed import DelayedPlanEnv
from ciphernav.sim.evaluation import evaluate_policy, evaluation_seed
from ciphernav.sim.latency import Latency
from ciphernav.sim.obstacle_nav import ObstacleNavEnv


def _plan_policy(plan: int):
    """A deterministic plan from the image: steer away from the nearer half of the view."""
    def act(obs: np.ndarray) -> np.ndarray:
        frame = obs[:, 0, :, -50:].astype(np.float64) / 255.0
        left, right = frame[:, :, :25].mean(axis=(1, 2)), frame[:, :, 25:].mean(axis=(1, 2))
        ramp = np.linspace(1.0, 0.2, plan)
        lateral = np.clip(3.0 * (right - left), -1, 1)[:, None] * ramp
        return np.stack([lateral, 0.1 * ramp[None].repeat(len(obs), 0)], axis=-1).reshape(
            len(obs), -1)
    return act


@pytest.mark.parametrize("catch_up", [True, False])
@pytest.mark.parametrize("latency", [0.0, 0.35, 1.0])
def test_delayed_episode_flies_exactly_as_evaluation_under_the_same_latency(latency, catch_up):
    plan, cfg = 6, SimConfig()
    policy = _plan_policy(plan)
    expected = evaluate_policy(policy, 3, seed=2, config=cfg, latency=Latency(latency),
                               catch_up=catch_up)
    returns, steps, decisions = [], [], 0
    for e in range(3):
        env = DelayedPlanEnv(ObstacleNavEnv(cfg), plan, latency, cfg.dt, catch_up=catch_up)
        obs, _ = env.reset(seed=evaluation_seed(2, e))
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, info = env.step(policy(obs[None])[0])
            total, done = total + r, term or trunc
            decisions += 1
        returns.append(total)
        steps.append(info["flight"]["steps"])
    assert np.mean(returns) == pytest.approx(expected["mean_return"])
    assert np.mean(steps) == pytest.approx(expected["mean_steps"])
    assert decisions == expected["decisions"]


def test_one_decision_flies_the_control_steps_until_the_next_is_sent():
    cfg = SimConfig()
    env = DelayedPlanEnv(ObstacleNavEnv(cfg), 4, 0.35, cfg.dt)
    env.reset(seed=evaluation_seed(0, 0))
    steps = []
    for _ in range(4):
        _, _, term, trunc, info = env.step(np.zeros(8, np.float32))
        assert not (term or trunc)
        steps.append(info["steps"])
    assert steps == [3, 4, 3, 4]  # decisions sent at 0, 0.35, 0.7, 1.05 s: steps 0, 3, 7, 10


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_delayed_world_passes_the_gymnasium_checker_with_a_plan_action():
    cfg = SimConfig()
    env = DelayedPlanEnv(ObstacleNavEnv(cfg), 5, 0.5, cfg.dt)
    assert env.action_space.shape == (10,)
    check_env(env, skip_render_check=True)


def test_a_plan_of_no_commands_or_a_negative_latency_is_refused():
    with pytest.raises(ValueError, match="at least one command"):
        DelayedPlanEnv(ObstacleNavEnv(), 0, 0.5, 0.1)
    with pytest.raises(ValueError, match="latency"):
        DelayedPlanEnv(ObstacleNavEnv(), 3, -1.0, 0.1)
