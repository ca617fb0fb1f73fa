import json

import pytest
from typer.testing import CliRunner

import ciphernav.rl.train
from ciphernav.cli.main import app
from ciphernav.rl.demo import shipped_teacher
from ciphernav.sim.evaluation import evaluate_policy, straight_policy

runner = CliRunner()


def test_shipped_teacher_is_in_the_package_and_small():
    path = shipped_teacher()
    assert path.is_file()
    assert path.stat().st_size <= 20 * 2**20


def test_evaluate_command_flies_the_shipped_teacher_and_writes_json(tmp_path):
    out = tmp_path / "eval.json"
    result = runner.invoke(app, ["evaluate", "--policy", str(shipped_teacher()),
                                 "--episodes", "4", "--seed", "3", "--json", str(out)])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert figures["episodes"] == 4
    assert 0.0 <= figures["success_rate"] <= 1.0
    assert figures["provenance"]["commit"]


def test_evaluate_command_refuses_a_file_that_is_not_a_policy(tmp_path):
    bogus = tmp_path / "x.zip"
    bogus.write_text("hello")
    result = runner.invoke(app, ["evaluate", "--policy", str(bogus), "--episodes", "1"])
    assert result.exit_code != 0
    assert "not a ciphernav" in str(result.exception) + result.output


def test_evaluate_straight_flies_the_baseline_that_never_steers(tmp_path):
    out = tmp_path / "straight.json"
    result = runner.invoke(app, ["evaluate", "--policy", "straight", "--episodes", "6",
                                 "--json", str(out)])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert figures["policy"] == "straight" and figures["episodes"] == 6
    want = evaluate_policy(straight_policy, 6, 0)
    assert figures["success_rate"] == want["success_rate"]
    assert figures["mean_steps"] == want["mean_steps"]


@pytest.mark.parametrize("flag, flown", [([], True), (["--no-catch-up"], False),
                                          (["--catch-up"], True)])
def test_evaluate_catches_up_as_the_world_does_unless_told(tmp_path, flag, flown):
    out = tmp_path / "late.json"
    result = runner.invoke(app, ["evaluate", "--policy", "straight", "--episodes", "1",
                                 "--latency", "0.5", *flag, "--json", str(out)])
    assert result.exit_code == 0, result.output
    assert json.loads(out.read_text())["catch_up"] is flown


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


def test_train_passes_the_curriculum_reward_terms_and_entropy_schedule_to_ppo(tmp_path, seen):
    result = runner.invoke(app, ["train", "--out", str(tmp_path), "--train-difficulty", "medium",
                                 "--train-difficulty", "hard", "--train-reward",
                                 "clearance_penalty=0.3", "--train-reward",
                                 "clearance_distance=1.5", "--ent-coef", "0.01",
                                 "--ent-coef-final", "0"])
    assert result.exit_code == 0, result.output
    cfg = seen["cfg"]
    assert cfg.train_difficulties == ("medium", "hard") and cfg.difficulty == "medium"
    assert cfg.train_rewards == {"clearance_penalty": 0.3, "clearance_distance": 1.5}
    assert cfg.ent_coef == 0.01 and cfg.ent_coef_final == 0.0


@pytest.mark.parametrize("args, message", [
    (["--train-reward", "clearance_penalty"], "is not TERM=NUMBER"),
    (["--train-reward", "clearance_penalty=lots"], "is not TERM=NUMBER"),
    (["--train-reward", "max_depth=3"], "is not a reward term"),
    (["--train-difficulty", "brutal"], "unknown training difficulty"),
    (["--ent-coef", "0.01", "--ent-coef-final", "0.1"], "ent_coef_final must lie in"),
])
def test_train_refuses_a_malformed_curriculum_reward_or_entropy_schedule(tmp_path, seen, args,
                                                                          message):
    result = runner.invoke(app, ["train", "--out", str(tmp_path), *args])
    assert result.exit_code == 2
    assert message in " ".join(result.output.replace("│", " ").split())
    assert "cfg" not in seen
