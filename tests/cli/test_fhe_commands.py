import pytest
from typer.testing import CliRunner

from ciphernav.cli.main import app

runner = CliRunner()


@pytest.mark.parametrize("command", [["compile", "--out"], ["fhe-eval", "--json"]])
def test_a_ring_limit_that_is_not_a_power_of_two_is_refused_before_any_work(tmp_path, command):
    res = runner.invoke(app, [*command, str(tmp_path / "out"), "--model",
                              str(tmp_path / "missing.pt"), "--max-ring", "100000"])
    assert res.exit_code == 2
    message = " ".join(res.output.replace("│", " ").split())
    assert "--max-ring must be a power of two >= 1024, got 100000" in message
    assert not (tmp_path / "out").exists()
