"""A short PPO run in the PyFlyt world (`train --env pyflyt`), end to end."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("PyFlyt", reason="PyFlyt is not installed: `make setup` installs it")

from ciphernav.config import PPOConfig  # noqa: E402
from ciphernav.rl.policy import load_teacher  # noqa: E402
from ciphernav.rl.train import train  # noqa: E402
from ciphernav.sim.pyflyt_nav import pyflyt_factory  # noqa: E402


def test_a_training_smoke_run_in_pyflyt_writes_a_teacher_and_its_figures(tmp_path):
    cfg = PPOConfig(timesteps=64, n_envs=1, n_steps=32, batch_size=32, n_epochs=1,
                    eval_episodes=1, torch_threads=1, checkpoint_every=32,
                    validation_episodes=1)
    result = train(cfg, tmp_path, progress=False, world=pyflyt_factory())
    saved = json.loads((tmp_path / "train.json").read_text())
    assert saved["world"] == result["world"] == "pyflyt"
    assert saved["timesteps"] >= 64 and saved["evaluation"]["episodes"] == 1
    assert 0.0 <= saved["straight_flight"]["success_rate"] <= 1.0
    assert len(saved["selection"]["candidates"]) >= 2
    load_teacher(tmp_path / "teacher.zip")
