"""A short PPO run in the PyFlyt world through `ciphernav train --env pyflyt`, end to end."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

pytest.importorskip("PyFlyt", reason="PyFlyt is not installed: `make setup` installs it")

from ciphernav.cli.main import app  # noqa: E402
from ciphernav.cli.worlds import world_named  # noqa: E402
from ciphernav.config import PPOConfig  # noqa: E402
from ciphernav.rl.policy import load_teacher  # noqa: E402
from ciphernav.rl.train import make_model  # noqa: E402


def test_a_training_smoke_run_in_pyflyt_writes_a_teacher_and_its_figures(tmp_path):
    result = CliRunner().invoke(app, [
        "train", "--env", "pyflyt", "--out", str(tmp_path), "--timesteps", "64", "--n-envs", "1",
        "--eval-episodes", "1", "--validation-episodes", "1", "--checkpoint-every", "128"])
    assert result.exit_code == 0, result.output
    saved = json.loads((tmp_path / "train.json").read_text())
    assert saved["world"] == "pyflyt" and saved["timesteps"] >= 64
    assert saved["config"]["validation_episodes"] == 1
    assert saved["config"]["checkpoint_every"] == 128
    assert saved["evaluation"]["episodes"] == saved["straight_flight"]["episodes"] == 1
    rows = saved["selection"]["candidates"]
    assert [r["file"] for r in rows] == ["checkpoints/teacher_128_steps.zip",
                                         "checkpoints/teacher_256_steps.zip", "teacher_final.zip"]
    load_teacher(tmp_path / "teacher.zip")


def test_pyflyt_training_worlds_are_made_with_their_reward_terms_and_difficulty():
    cfg = PPOConfig(n_envs=1, n_steps=16, batch_size=16, timesteps=16,
                    train_rewards={"clearance_penalty": 0.7}, train_difficulties=("hard",))
    model = make_model(cfg, world=world_named("pyflyt"))
    assert model.env is not None
    try:
        model.env.reset()
        (made,) = model.env.get_attr("cfg")
        assert made.clearance_penalty == 0.7 and made.difficulty == "hard"
    finally:
        model.env.close()
