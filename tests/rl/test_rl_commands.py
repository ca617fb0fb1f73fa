import json

from typer.testing import CliRunner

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
