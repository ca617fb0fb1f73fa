"""pipeline.export: one ExportConfig builds the Program, and compile writes it with its
settings."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from ciphernav.config import ExportConfig
from ciphernav.fhe import program as P
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.files import save_model
from ciphernav.pipeline import export as E
from ciphernav.pipeline.log import Log


def test_export_program_takes_the_margins_and_the_comparator_target_of_the_config():
    calib = np.linspace(-4, 4, 81)[:, None]
    layers = [nn.ReLU(), nn.Tanh()]
    default, _ = E.export_program(layers, (1,), calib, ExportConfig())
    wide, _ = E.export_program(layers, (1,), calib, ExportConfig(tanh_margin=1.4, margin=1.2))
    assert default.ops[0].attrs["scale"] == pytest.approx(4 * 1.1)
    assert default.ops[1].attrs["interval"][1] == pytest.approx(4 * 1.1)
    assert wide.ops[0].attrs["scale"] == pytest.approx(4 * 1.2)
    assert wide.ops[1].attrs["interval"][1] == pytest.approx(4 * 1.4)
    loose, _ = E.export_program(layers, (1,), calib, ExportConfig(relu_target_mae=0.05))
    assert len(loose.ops[0].attrs["stages"]) <= len(default.ops[0].attrs["stages"])


def test_compile_model_saves_the_program_with_its_export_settings(tmp_path: Path, monkeypatch,
                                                                   insecure_ckks):
    torch.manual_seed(0)
    model = tmp_path / "student_fhe.pt"
    save_model(model, FHEStudent(), "fhe_student")
    rng = np.random.default_rng(0)
    monkeypatch.setattr(E, "calibration_frames",
                        lambda model, config, world: rng.random((4, 1, 50, 150)))
    lines: list[str] = []
    config = ExportConfig(calibration_episodes=1)
    plan = E.compile_model(model, tmp_path / "program", config, insecure_ckks,
                           log=Log(info=lines.append))
    written = json.loads((tmp_path / "program" / "export.json").read_text())
    assert written["kind"] == "fhe_student" and written["calibration_episodes"] == 1
    assert written["calibration_world"] == "builtin"
    assert written["relu_target_mae"] == config.relu_target_mae
    assert written["plan"] == json.loads(json.dumps(plan.summary()))
    assert P.load(tmp_path / "program").input_shape == (1, 50, 150)
    assert lines[0].startswith("exporting") and "depth" in lines[-1]
