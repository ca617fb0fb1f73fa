"""A short PPO run in the PyFlyt world through `ciphernav train --env pyflyt`, end to end."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

pytest.importorskip("PyFlyt", reason="PyFlyt is not installed: `make setup` installs it")

from ciphernav.cli.main import app  # noqa: E402
from ciphernav.rl.policy import load_teacher  # noqa: E402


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
