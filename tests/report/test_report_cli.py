"""`ciphernav report`, and the model-file lookup and export options of `ciphernav bench`."""

from __future__ import annotations

from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from ciphernav.cli import report_commands
from ciphernav.cli.main import app
from ciphernav.cli.report_commands import model_files

FIXTURES = Path(__file__).parent / "fixtures" / "run"


def test_report_command_writes_markdown_and_figures(tmp_path: Path) -> None:
    res = CliRunner().invoke(app, ["report", "--runs", str(FIXTURES), "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "report.md").read_text()
    assert "paper Table 2" in md and (tmp_path / "sweep.png").is_file()


def test_bench_model_lookup(tmp_path: Path) -> None:
    (tmp_path / "student2.pt").write_bytes(b"x")
    assert model_files([], tmp_path) == {"student2": tmp_path / "student2.pt"}
    assert model_files(["fhe_student=a/b.pt"], None) == {"fhe_student": Path("a/b.pt")}
    with pytest.raises(typer.BadParameter):
        model_files(["nobody=a.pt"], None)
    with pytest.raises(typer.BadParameter):
        model_files([], tmp_path / "empty")


def test_bench_model_lookup_finds_the_shipped_teacher_zip_and_a_run_folders_teacher_pt(
        tmp_path: Path) -> None:
    shipped = model_files([], None)
    assert shipped["teacher"].name == "teacher.zip" and shipped["teacher"].is_file()
    assert set(shipped) == {"teacher", "student1", "student2", "fhe_student"}
    (tmp_path / "teacher.zip").write_bytes(b"x")
    (tmp_path / "teacher.pt").write_bytes(b"x")
    assert model_files([], tmp_path) == {"teacher": tmp_path / "teacher.pt"}


def test_bench_exports_under_the_tanh_margin_it_is_given(tmp_path, monkeypatch):
    asked = {}
    monkeypatch.setattr(report_commands, "run_bench", lambda *a, **kw: asked.update(kw))
    model = tmp_path / "student2.pt"
    model.write_bytes(b"x")
    res = CliRunner().invoke(app, ["bench", "--model", f"student2={model}", "--tanh-margin",
                                   "1.4", "--relu-mae", "0.015", "--out", str(tmp_path / "b.json")])
    assert res.exit_code == 0, res.output
    assert asked["export"].tanh_margin == 1.4 and asked["export"].relu_target_mae == 0.015
