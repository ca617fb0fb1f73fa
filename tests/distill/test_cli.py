import json

import pytest
import torch
from typer.testing import CliRunner

from ciphernav.cli.main import app
from ciphernav.models.files import save_model
from ciphernav.models.student import ConvPolicyNet, student2

runner = CliRunner()


def test_collect_command_writes_data_and_its_json(tmp_path):
    torch.manual_seed(0)
    save_model(tmp_path / "t.pt", ConvPolicyNet().eval(), "teacher-export")
    res = runner.invoke(app, ["collect", "--policy", str(tmp_path / "t.pt"), "--steps", "40",
                              "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 0, res.output
    meta = json.loads((tmp_path / "d.json").read_text())
    assert meta["steps"] == 40 and "provenance" in meta


def test_evaluate_command_flies_a_student_file(tmp_path):
    torch.manual_seed(0)
    save_model(tmp_path / "s.pt", student2(filters=4, features_dim=8, trunk_hidden=8), "student2")
    res = runner.invoke(app, ["evaluate", "--policy", str(tmp_path / "s.pt"), "--episodes", "2",
                              "--json", str(tmp_path / "e.json")])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "e.json").read_text())["episodes"] == 2


def test_sweep_time_refuses_filter_counts_the_sweep_does_not_have(tmp_path):
    sweep = {"data": str(tmp_path / "d.npz"),
             "results": [{"filters": 16, "model": str(tmp_path / "student2_f16.pt")}]}
    (tmp_path / "sweep.json").write_text(json.dumps(sweep))
    res = runner.invoke(app, ["sweep-time", "--out", str(tmp_path), "--filters", "32"])
    assert res.exit_code == 2
    message = " ".join(res.output.replace("│", " ").split())
    assert "has filters [16], asked [32]" in message
    assert json.loads((tmp_path / "sweep.json").read_text()) == sweep


def test_distill_fhe_refuses_a_convolution_too_wide_for_one_ciphertext_and_writes_nothing(
        tmp_path):
    res = runner.invoke(app, ["distill-fhe", "--teacher", str(tmp_path / "t.pt"), "--out",
                              str(tmp_path / "run"), "--filters", "64"])
    assert res.exit_code == 2
    message = " ".join(res.output.replace("│", " ").split())
    assert "does not fit 8192 slots" in message
    assert not (tmp_path / "run").exists()


def test_distill_fhe_refuses_a_shape_whose_convolution_does_not_fit_a_ciphertext(tmp_path):
    res = runner.invoke(app, ["distill-fhe", "--teacher", str(tmp_path / "t.pt"), "--out",
                              str(tmp_path / "run"), "--no-fc2", "--filters", "40"])
    assert res.exit_code == 2
    assert "does not fit 8192 slots" in " ".join(res.output.replace("│", " ").split())
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize(("shape", "depth"), [
    (["--hidden", "8", "--filters", "4"], 8),
    (["--hidden", "64", "--filters", "4", "--kernel", "6", "--no-fc2"], 5)])
def test_distill_fhe_writes_the_student_and_its_compiled_program(tmp_path, shape, depth):
    torch.manual_seed(0)
    save_model(tmp_path / "t.pt", ConvPolicyNet().eval(), "teacher-export")
    res = runner.invoke(app, ["distill-fhe", "--teacher", str(tmp_path / "t.pt"), "--out",
                              str(tmp_path / "run"), "--steps", "60", "--epochs", "1",
                              "--episodes", "1", *shape])
    assert res.exit_code == 0, res.output
    run = tmp_path / "run"
    assert (run / "student_fhe.pt").is_file() and (run / "distill.json").is_file()
    assert (run / "program" / "program.json").is_file()
    plan = json.loads((run / "program" / "export.json").read_text())["plan"]
    assert plan["params"]["security_level"] == "HEStd_128_classic"
    assert plan["params"]["depth"] == depth
    assert not any(s["step"] == "bootstrap" for s in plan["steps"])
