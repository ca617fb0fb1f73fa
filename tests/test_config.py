"""config: the export settings are validated where they are made."""

from __future__ import annotations

import pytest

from ciphernav import config
from ciphernav.config import ExportConfig


def test_export_config_round_trips_through_json(tmp_path):
    cfg = ExportConfig(tanh_margin=1.4, calibration_episodes=6)
    assert config.load(ExportConfig, config.save(cfg, tmp_path / "export.json")) == cfg


@pytest.mark.parametrize(("field", "value", "message"), [
    ("relu_target_mae", 0.0, "relu_target_mae must be positive"),
    ("tanh_margin", 0.9, "tanh_margin must be >= 1"),
    ("margin", 0.5, "margin must be >= 1"),
    ("calibration_episodes", 0, "calibration_episodes must be >= 1"),
    ("calibration_every", 0, "calibration_every must be >= 1"),
])
def test_export_config_refuses_settings_that_build_no_program(field, value, message):
    with pytest.raises(ValueError, match=message):
        ExportConfig(**{field: value})
