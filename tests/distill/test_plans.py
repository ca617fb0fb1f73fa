"""Plan labels and DAgger under latency (`distill.plans`), on a tiny untrained teacher."""

import copy
import dataclasses

import numpy as np
import pytest
import torch

from ciphernav.config import DistillConfig
from ciphernav.distill.data import teacher_labels, training_world
from ciphernav.distill.fhe import initial_student, train_fhe_student
from ciphernav.distill.losses import normalized_mse
from ciphernav.distill.plans import (
    collect_flight_plans,
    collect_plans,
    teacher_plans,
)
from ciphernav.models.files import save_model
from ciphernav.models.student import ConvPolicyNet
from ciphernav.rl.policies import model_batch_policy
from ciphernav.sim.latency import Drone
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

CFG = DistillConfig(batch_size=32, learning_rate=3e-3, fhe_epochs=4, fhe_filters=2,
                    fhe_hidden=8, collect_envs=6, holdout_fraction=0.2, torch_threads=1,
                    collect_seed=4000)


@pytest.fixture(scope="module")
def teacher():
    torch.manual_seed(1)
    torch.set_num_threads(1)
    net = ConvPolicyNet().eval()
    with torch.no_grad():  # a teacher that steers, so plans are not constant
        net.action_net.weight.mul_(30.0)
    return net


def test_a_teacher_plan_flown_open_loop_retraces_the_teachers_closed_loop_path(teacher):
    env = ObstacleNavEnv()
    obs, _ = env.reset(seed=11)
    for _ in range(5):
        obs, *_ = env.step(np.array([0.3, -0.2]))
    plan = teacher_plans(teacher, [copy.deepcopy(env)], obs[None], 12)[0]
    closed, open_loop = copy.deepcopy(env), copy.deepcopy(env)
    o = obs
    for t in range(12):
        a = np.clip(teacher(torch.as_tensor(o[None]).float() / 255.0)[0].detach().numpy(), -1, 1)
        np.testing.assert_allclose(a, plan[t], atol=1e-6)
        o, *_ = closed.step(a)
        open_loop.step(plan[t])
        np.testing.assert_allclose(open_loop.pos, closed.pos, atol=1e-9)
    assert np.ptp(plan[:, 0]) > 0          # the plan is not one held command
    np.testing.assert_allclose(env.predict_path(plan)[-1], closed.pos, atol=1e-9)


def test_collected_plans_start_with_the_teachers_action_and_keep_every_nth_step(teacher):
    ds = collect_plans(teacher, 60, 5, CFG, latencies=(0.0, 0.3), every=2, progress=False)
    assert ds.action.shape == (60, 10) and ds.meta["plan_steps"] == 5
    _, _, act = teacher_labels(teacher, ds.obs)
    np.testing.assert_allclose(ds.action[:, :2], act, atol=1e-5)
    assert ds.holdout.any() and not ds.holdout.all()
    assert ds.meta["latencies"] == [0.0, 0.3] and ds.meta["every"] == 2


def _plan_loss(net, ds) -> float:
    with torch.no_grad():
        pred = torch.clamp(net(torch.as_tensor(ds.obs).float() / 255.0), -1, 1)
        target = torch.as_tensor(ds.action)
        return float(normalized_mse(pred, target, target.var(dim=0).clamp_min(1e-6)))


def test_one_dagger_round_lowers_the_loss_on_the_states_the_student_visits(teacher, tmp_path):
    base = collect_plans(teacher, 240, 4, CFG, progress=False)
    student, _ = train_fhe_student(base, CFG, progress=False)
    path = tmp_path / "plan_student.pt"
    save_model(path, student, "fhe_student")
    visited = collect_plans(teacher, 240, 4, dataclasses.replace(CFG, collect_seed=5000),
                            flyer=model_batch_policy(student), latencies=(0.4,),
                            progress=False)
    before = _plan_loss(student, visited)
    joined = dataclasses.replace(base, **{k: np.concatenate([getattr(base, k),
                                                             getattr(visited, k)])
                                          for k in ("obs", "features", "latent", "action",
                                                    "episode", "perturbed", "holdout")})
    again, _ = train_fhe_student(joined, dataclasses.replace(CFG, fhe_init=str(path)),
                                 progress=False)
    assert _plan_loss(again, visited) < before


def test_a_student_grown_from_a_one_action_model_starts_by_holding_its_action(teacher,
                                                                               tmp_path):
    one = collect_plans(teacher, 40, 1, CFG, progress=False)
    student, _ = train_fhe_student(one, dataclasses.replace(CFG, fhe_epochs=1),
                                   progress=False)
    path = tmp_path / "one.pt"
    save_model(path, student, "fhe_student")
    grown = initial_student(dataclasses.replace(CFG, fhe_init=str(path)), 6).eval()
    x = torch.as_tensor(one.obs[:4]).float() / 255.0
    with torch.no_grad():
        out = grown(x).reshape(4, 3, 2)
        for k in range(3):
            np.testing.assert_allclose(out[:, k], student(x), atol=1e-6)
    with pytest.raises(ValueError, match="cannot start from it"):
        initial_student(dataclasses.replace(CFG, fhe_init=str(path)), 5)


def test_queued_commands_are_the_rest_of_the_plan_then_its_last_held():
    d = Drone(0.1)
    assert d.upcoming(2).tolist() == [[0.0, 0.0], [0.0, 0.0]]      # hover first
    d.ask(np.array([[0.1, 0.0], [0.2, 0.0], [0.3, 0.0]]), 0.0)
    d.advance()
    assert d.upcoming(4)[:, 0].tolist() == [0.2, 0.3, 0.3, 0.3]


def test_queued_commands_include_the_catch_up_past_a_one_command_plan():
    d = Drone(0.1, catch_up=True)
    for _ in range(2):                       # hover 2 steps while the answer is on its way
        d.deliver()
        if d.wants_decision:
            d.ask(np.array([0.3, 0.0]), 0.2)
        d.command()
        d.advance()
    d.deliver()                              # lands at step 2: 2 x 0.3 to catch up over 2 steps
    np.testing.assert_allclose(d.upcoming(4)[:, 0], [0.6, 0.6, 0.3, 0.3])


def test_arrival_labels_start_with_what_the_drone_flies_until_the_answer_lands(teacher):
    ds = collect_plans(teacher, 30, 8, CFG, latencies=(0.3,), progress=False,
                       from_arrival=True, catch_up=False)
    plans = ds.action.reshape(30, 8, 2)
    # the teacher flies one-command plans: until an answer asked now lands (3 steps at 0.3 s)
    # the drone (not catching up) holds one command, and only then do the teacher's own
    # commands follow
    np.testing.assert_allclose(plans[:, 1], plans[:, 0])
    np.testing.assert_allclose(plans[:, 2], plans[:, 0])
    assert ds.meta["labels_from"] == "arrival" and ds.meta["catch_up"] is False
    assert np.abs(plans[:, 3:] - plans[:, :1]).max() > 0


def test_flight_plans_equal_the_plans_flown_on_a_copy_of_the_world(teacher):
    ds = collect_flight_plans(teacher, 60, 6, CFG, every=2, progress=False)
    assert ds.action.shape == (60, 12) and ds.meta["labels_from"] == "flight"
    assert not ds.perturbed.any() and ds.meta["world"] == "builtin"
    assert ds.meta["noise_levels"] == [0.0] and ds.meta["burst_prob"] == 0.0  # as flown
    plans = ds.action.reshape(60, 6, 2)
    env = ObstacleNavEnv()
    obs, _ = env.reset(seed=training_world(CFG, 0))
    first = np.flatnonzero(ds.episode == 0)
    for row in first:  # episode 0 stores its steps 0, 2, 4, ...
        np.testing.assert_array_equal(ds.obs[row], obs)
        np.testing.assert_allclose(plans[row], teacher_plans(
            teacher, [copy.deepcopy(env)], obs[None], 6)[0], atol=1e-6)
        for a in teacher_plans(teacher, [copy.deepcopy(env)], obs[None], 2)[0]:
            obs, *_ = env.step(a)
    assert len(first) >= 2
