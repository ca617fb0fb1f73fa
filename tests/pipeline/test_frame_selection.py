"""pipeline.frames: which worlds calibrate, and how held-out frames are picked."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ciphernav.config import ExportConfig
from ciphernav.pipeline import frames as F
from ciphernav.pipeline.errors import PipelineError


def test_calibration_flies_the_first_training_side_worlds_of_the_config():
    assert F.calibration_seeds(ExportConfig()) == list(range(100_000, 100_012))
    assert F.calibration_seeds(ExportConfig(calibration_episodes=2)) == [100_000, 100_001]


def test_calibration_frames_keep_every_nth_frame_in_the_unit_range(monkeypatch):
    seen = {}

    def record(policy, seeds, every, world):
        seen.update(seeds=seeds, every=every, world=world.name)
        return np.full((3, 1, 50, 150), 255, dtype=np.uint8)

    monkeypatch.setattr(F, "load_batch_policy", lambda model: "policy")
    monkeypatch.setattr(F, "record_frames", record)
    got = F.calibration_frames(Path("m.pt"), ExportConfig(calibration_episodes=3,
                                                          calibration_every=4))
    assert seen == {"seeds": [100_000, 100_001, 100_002], "every": 4, "world": "builtin"}
    assert got.max() == 1.0


def test_spread_takes_evenly_spaced_frames_scaled_to_one():
    pool = np.arange(11, dtype=np.uint8).reshape(11, 1, 1, 1) * 25
    got = F.spread(pool, 3)
    np.testing.assert_allclose(got.ravel(), np.array([0, 125, 250]) / 255.0)


def test_spread_of_more_frames_than_the_pool_holds_is_refused():
    with pytest.raises(PipelineError, match="only 2 held-out frames available, 3 asked"):
        F.spread(np.zeros((2, 1, 1, 1), dtype=np.uint8), 3)


def test_one_world_is_flown_per_ten_frames_and_at_least_two():
    assert [F.pool_worlds(n) for n in (1, 20, 35, 500)] == [2, 2, 3, 50]


def test_held_out_pool_flies_the_evaluation_worlds_of_the_seed(monkeypatch):
    seen = {}

    def record(policy, seeds, every):
        seen.update(seeds=seeds, every=every)
        return np.zeros((4, 1, 50, 150), dtype=np.uint8)

    monkeypatch.setattr(F, "load_batch_policy", lambda model: "policy")
    monkeypatch.setattr(F, "record_frames", record)
    F.held_out_pool(Path("m.pt"), 2, F.HeldOut(seed=1))
    assert seen == {"seeds": [F.evaluation_seed(1, 0), F.evaluation_seed(1, 1)], "every": 5}


def test_a_negative_evaluation_seed_is_refused():
    with pytest.raises(ValueError, match="evaluation seed must be >= 0"):
        F.HeldOut(seed=-1)
