"""pipeline.evaluation: a model run encrypted on held-out frames and the memory settings."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from ciphernav.config import ExportConfig
from ciphernav.metrics import r2
from ciphernav.pipeline import evaluation as E
from ciphernav.pipeline.evaluation import MemorySettings
from ciphernav.pipeline.export import ExportedModel, export_program
from ciphernav.pipeline.frames import HeldOut


def test_a_negative_plaintext_cache_budget_is_refused():
    with pytest.raises(ValueError, match="plaintext_cache_bytes must be >= 0"):
        MemorySettings(plaintext_cache_bytes=-1)


def test_evaluate_model_runs_held_out_frames_encrypted_and_records_its_settings(
        insecure_ckks, monkeypatch, tmp_path):
    torch.manual_seed(0)
    layers = [nn.Conv2d(1, 2, 2, stride=2), nn.Flatten(), nn.Linear(12, 4), nn.Tanh(),
              nn.Linear(4, 2)]
    rng = np.random.default_rng(5)
    export = ExportConfig(tanh_margin=1.4)
    program, report = export_program(layers, (1, 4, 6), rng.random((16, 1, 4, 6)), export)
    pool = rng.integers(0, 256, (30, 1, 4, 6), dtype=np.uint8)
    monkeypatch.setattr(E, "export_model", lambda model, config, head: ExportedModel(
        program, report, layers, {"kind": "tiny"}))
    monkeypatch.setattr(E, "held_out_pool", lambda model, worlds, source: pool)
    done: list[int] = []
    run = E.evaluate_model(tmp_path / "m.pt", 3, HeldOut(seed=0), export, insecure_ckks,
                           on_sample=lambda i, seconds: done.append(i))
    fig = run.figures
    assert done == [0, 1, 2] and run.frames.shape == (3, 1, 4, 6) and fig["samples"] == 3
    assert fig["kind"] == "tiny" and fig["tanh_margin"] == 1.4
    assert fig["calibration_episodes"] == export.calibration_episodes
    assert fig["out_of_range"]["frames"] == 30 and fig["r2_vs_plain"] > 0.99
    assert fig["r2_vs_torch"] == pytest.approx(r2(fig["torch_outputs"], fig["encrypted_outputs"]))
