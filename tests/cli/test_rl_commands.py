"""`ciphernav train`'s curriculum and reward options reach PPOConfig, or are refused clearly."""

import pytest
from typer.testing import CliRunner

import ciphernav.rl.train
from ciphernav.cli.main import app

runner = CliRunner()


@pytest.fixture
def seen(monkeypatch):
    """The PPOConfig `ciphernav train` hands to the trainer (which does not run)."""
    seen = {}

    def fake_train(cfg, out, progress, world):
        seen["cfg"] = cfg
        figures = {"success_rate": 0.0, "episodes": 1}
        return {"evaluation": figures, "straight_flight": figures, "wall_seconds": 0.0}

    monkeypatch.setattr(ciphernav.rl.train, "train", fake_train)
    return seen


def test_train_passes_the_difficulty_curriculum_and_reward_terms_to_ppo(tmp_path, seen):
    result = runner.invoke(app, ["train", "--out", str(tmp_path), "--train-difficulty", "medium",
                                 "--train-difficulty", "hard", "--train-reward",
                                 "clearance_penalty=0.3", "--train-reward",
                                 "clearance_distance=1.5"])
    assert result.exit_code == 0, result.output
    cfg = seen["cfg"]
    assert cfg.train_difficulties == ("medium", "hard") and cfg.difficulty == "medium"
    assert cfg.train_rewards == {"clearance_penalty": 0.3, "clearance_distance": 1.5}


@pytest.mark.parametrize("args, message", [
    (["--train-reward", "clearance_penalty"], "is not TERM=NUMBER"),
    (["--train-reward", "clearance_penalty=lots"], "is not TERM=NUMBER"),
    (["--train-reward", "max_depth=3"], "is not a reward term"),
    (["--train-difficulty", "brutal"], "unknown training difficulty"),
])
def test_train_refuses_a_malformed_curriculum_or_reward_term(tmp_path, seen, args, message):
    result = runner.invoke(app, ["train", "--out", str(tmp_path), *args])
    assert result.exit_code == 2
    assert message in " ".join(result.output.replace("│", " ").split())
    assert "cfg" not in seen
