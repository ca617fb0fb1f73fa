import json

import numpy as np
import pytest
import torch

from ciphernav.config import PPOConfig
from ciphernav.rl.policy import NotATeacherError, TeacherPolicy, load_teacher
from ciphernav.rl.train import (
    EntropySchedule,
    entropy_coefficient,
    learning_rate,
    make_model,
    plan_size,
    train,
    training_options,
    warm_up_critic,
)


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    cfg = PPOConfig(timesteps=256, n_envs=2, n_steps=64, batch_size=64, n_epochs=1,
                    eval_episodes=2, torch_threads=1, checkpoint_every=128,
                    validation_episodes=2)
    return out, train(cfg, out, progress=False)


def test_training_smoke_run_writes_teacher_and_figures(smoke_run):
    out, result = smoke_run
    assert (out / "teacher.zip").is_file()
    saved = json.loads((out / "train.json").read_text())
    assert saved["timesteps"] >= 256
    assert {"success_rate", "collision_rate", "mean_return", "mean_steps"} <= set(
        saved["evaluation"])
    assert set(saved["provenance"]) >= {"commit", "command", "machine"}


def test_teacher_is_the_checkpoint_that_flies_best_on_validation_worlds(smoke_run):
    out, result = smoke_run
    rows = result["selection"]["candidates"]
    assert [r["file"] for r in rows][-1] == "teacher_final.zip" and len(rows) >= 2
    best = max(r["validation_success"] for r in rows)
    chosen = next(r for r in rows if r["file"] == result["selection"]["chosen"])
    assert chosen["validation_success"] == best
    assert (out / "teacher.zip").read_bytes() == (out / chosen["file"]).read_bytes()


def test_trained_teacher_loads_in_eval_mode_with_shared_trunk(smoke_run):
    out, _ = smoke_run
    model = load_teacher(out / "teacher.zip")
    assert isinstance(model.policy, TeacherPolicy)
    assert not model.policy.training
    trunk = model.policy.mlp_extractor.trunk
    assert model.policy.action_net.in_features == trunk.latent_dim == 64
    assert model.policy.value_net.in_features == 64


def test_file_that_is_not_a_teacher_is_refused(tmp_path):
    bogus = tmp_path / "teacher.zip"
    bogus.write_bytes(b"not a zip at all")
    with pytest.raises(NotATeacherError, match="not a ciphernav teacher"):
        load_teacher(bogus)


def test_missing_policy_file_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no policy file"):
        load_teacher(tmp_path / "nothing.zip")


def test_learning_rate_decays_linearly_to_the_final_value():
    cfg = PPOConfig(learning_rate=1e-4, learning_rate_final=1e-5)
    schedule = learning_rate(cfg)
    assert callable(schedule)
    assert schedule(1.0) == pytest.approx(1e-4) and schedule(0.0) == pytest.approx(1e-5)
    assert schedule(0.5) == pytest.approx(5.5e-5)
    assert learning_rate(PPOConfig(learning_rate=2e-4)) == 2e-4


def test_final_learning_rate_above_the_start_is_refused():
    with pytest.raises(ValueError, match="learning_rate_final"):
        PPOConfig(learning_rate=1e-4, learning_rate_final=1e-3)


def test_entropy_bonus_decays_linearly_to_the_final_value():
    schedule = entropy_coefficient(PPOConfig(ent_coef=0.01, ent_coef_final=0.0))
    assert schedule(1.0) == pytest.approx(0.01) and schedule(0.0) == 0.0
    assert schedule(0.25) == pytest.approx(0.0025)
    assert entropy_coefficient(PPOConfig(ent_coef=0.02))(0.0) == pytest.approx(0.02)


@pytest.mark.parametrize("start, final", [(0.01, 0.02), (0.01, -0.001), (-0.01, None)])
def test_entropy_bonus_that_is_negative_or_grows_is_refused(start, final):
    with pytest.raises(ValueError, match="ent_coef"):
        PPOConfig(ent_coef=start, ent_coef_final=final)


def test_each_ppo_update_uses_the_scheduled_entropy_bonus(smoke_run):
    out, _ = smoke_run
    cfg = PPOConfig(n_envs=1, n_steps=64, batch_size=64, n_epochs=1, timesteps=256, seed=3,
                    init=str(out / "teacher.zip"), ent_coef=0.04, ent_coef_final=0.0)
    model = make_model(cfg)
    used, update = [], model.train

    def recording_update() -> None:
        used.append(model.ent_coef)
        update()

    model.train = recording_update
    model.learn(cfg.timesteps, callback=EntropySchedule(cfg, cfg.timesteps))
    assert used == pytest.approx([0.03, 0.02, 0.01, 0.0])


def test_fine_tuning_starts_from_the_given_teacher_with_this_runs_hyperparameters(smoke_run):
    out, _ = smoke_run
    start = load_teacher(out / "teacher.zip")
    cfg = PPOConfig(n_envs=1, n_steps=64, batch_size=64, timesteps=64, seed=3,
                    learning_rate=1e-3, learning_rate_final=5e-4,
                    init=str(out / "teacher.zip"))
    model = make_model(cfg)
    before = [p.detach().clone() for p in model.policy.parameters()]
    for a, b in zip(before, start.policy.parameters()):
        assert torch.equal(a, b)
    assert model.lr_schedule(1.0) == pytest.approx(1e-3) and model.n_steps == 64
    assert model.rollout_buffer.buffer_size == 64
    model.learn(64)
    assert any(not torch.equal(a, p) for a, p in zip(before, model.policy.parameters()))


def _norm_stats(model) -> list[torch.Tensor]:
    return [b.detach().clone() for n, b in model.policy.named_buffers() if "running" in n]


@pytest.mark.parametrize("frozen", [True, False])
def test_frozen_norm_keeps_the_running_statistics_while_ppo_updates(smoke_run, frozen):
    out, _ = smoke_run
    cfg = PPOConfig(n_envs=1, n_steps=64, batch_size=32, timesteps=64, seed=5,
                    init=str(out / "teacher.zip"), freeze_norm=frozen)
    model = make_model(cfg)
    stats, weights = _norm_stats(model), [p.detach().clone() for p in model.policy.parameters()]
    model.learn(64)
    kept = all(torch.equal(a, b) for a, b in zip(stats, _norm_stats(model)))
    assert kept == frozen
    assert any(not torch.equal(a, p) for a, p in zip(weights, model.policy.parameters()))


def test_critic_warmup_trains_the_value_head_alone_then_everything(smoke_run):
    out, _ = smoke_run
    cfg = PPOConfig(n_envs=1, n_steps=64, batch_size=32, timesteps=64, seed=6,
                    init=str(out / "teacher.zip"), critic_warmup=64)
    model = make_model(cfg)
    names = [n for n, _ in model.policy.named_parameters()]
    before = [p.detach().clone() for p in model.policy.parameters()]
    stats = _norm_stats(model)
    warm_up_critic(model, cfg.critic_warmup, progress=False)
    changed = {n for n, a, p in zip(names, before, model.policy.parameters())
               if not torch.equal(a, p)}
    assert changed and all(n.startswith("value_net.") for n in changed)
    assert all(torch.equal(a, b) for a, b in zip(stats, _norm_stats(model)))
    assert all(p.requires_grad for p in model.policy.parameters())


@pytest.mark.parametrize("detached", [True, False])
def test_detached_critic_value_loss_reaches_the_value_head_only(smoke_run, detached):
    out, _ = smoke_run
    cfg = PPOConfig(n_envs=1, n_steps=64, batch_size=32, timesteps=64, seed=7,
                    init=str(out / "teacher.zip"), detach_critic=detached)
    policy = make_model(cfg).policy
    obs = torch.as_tensor(np.random.default_rng(7).integers(0, 256, (4, 1, 50, 150)),
                          dtype=torch.float32)
    values, _, _ = policy.evaluate_actions(obs, torch.zeros(4, 2))
    values.sum().backward()
    reached = {n for n, p in policy.named_parameters()
               if p.grad is not None and p.grad.abs().sum() > 0}
    assert {n for n in reached if n.startswith("value_net.")}
    assert any(n.startswith("features_extractor.") for n in reached) != detached


def test_critic_warmup_without_a_teacher_to_keep_is_refused():
    with pytest.raises(ValueError, match="critic_warmup"):
        PPOConfig(critic_warmup=100)


def test_plan_teacher_grown_from_a_one_command_teacher_starts_as_its_action(smoke_run):
    out, _ = smoke_run
    base = load_teacher(out / "teacher.zip")
    cfg = PPOConfig(n_envs=1, n_steps=32, batch_size=32, timesteps=32, seed=4, plan=5,
                    latency=0.5, init=str(out / "teacher.zip"), init_log_std=-2.0)
    model = make_model(cfg)
    assert torch.all(model.policy.log_std == -2.0) and model.policy.log_std.shape == (10,)
    obs = np.random.default_rng(0).integers(0, 256, (3, 1, 50, 150), dtype=np.uint8)
    one = base.predict(obs, deterministic=True)[0]
    plan = model.predict(obs, deterministic=True)[0]
    assert plan.shape == (3, 10)
    np.testing.assert_allclose(plan.reshape(3, 5, 2), np.repeat(one[:, None], 5, axis=1),
                               atol=1e-6)
    model.learn(32)  # trains in the delayed world: one timestep is one decision
    assert model.num_timesteps >= 32


def test_delayed_world_training_evaluates_at_its_latency(tmp_path):
    cfg = PPOConfig(timesteps=64, n_envs=1, n_steps=32, batch_size=32, n_epochs=1,
                    eval_episodes=2, checkpoint_every=64, validation_episodes=2, plan=3,
                    latency=0.3)
    result = train(cfg, tmp_path, progress=False)
    assert result["evaluation"]["latency_seconds"] == 0.3
    assert result["config"]["plan"] == 3
    assert plan_size(load_teacher(tmp_path / "teacher.zip")) == 3


def test_a_difficulty_curriculum_sets_each_training_world_and_keeps_it_after_resets():
    cfg = PPOConfig(n_envs=2, n_steps=16, batch_size=16, timesteps=16, seed=7,
                    train_difficulties=("easy", "hard"))
    model = make_model(cfg)
    assert model.env is not None
    try:
        model.env.reset()
        model.env.reset()  # the options apply once; the worlds keep them
        assert [c.difficulty for c in model.env.get_attr("cfg")] == ["easy", "hard"]
    finally:
        model.env.close()


def test_an_unknown_training_difficulty_is_refused():
    with pytest.raises(ValueError, match="unknown training difficulty 'brutal'"):
        PPOConfig(train_difficulties=("medium", "brutal"))


def test_training_options_give_each_world_its_rewards_and_its_difficulty_in_turn():
    cfg = PPOConfig(n_envs=3, train_difficulties=("medium", "hard"),
                    train_rewards={"clearance_penalty": 0.3})
    assert training_options(cfg) == [
        {"clearance_penalty": 0.3, "difficulty": "medium"},
        {"clearance_penalty": 0.3, "difficulty": "hard"},
        {"clearance_penalty": 0.3, "difficulty": "medium"}]
    assert training_options(PPOConfig(n_envs=2)) == [{}, {}]


@pytest.mark.parametrize("rewards, match", [({"forward_speed": 5.0}, "not a reward term"),
                                            ({"collision_penalty": -1.0}, "must be >= 0"),
                                            ({"clearance_distance": 0.0}, "must be >= 0")])
def test_a_training_reward_that_is_no_reward_term_or_negative_is_refused(rewards, match):
    with pytest.raises(ValueError, match=match):
        PPOConfig(train_rewards=rewards)
