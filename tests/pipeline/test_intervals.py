"""pipeline.intervals: the interval check over held-out frames and its warning."""

from __future__ import annotations

import numpy as np

from ciphernav.fhe import program as P
from ciphernav.pipeline.intervals import (
    INTERVAL_FRAMES,
    interval_check,
    interval_warning,
    largest_share,
)
from ciphernav.pipeline.log import Log


def square_program() -> P.Program:
    return P.Program((1, 2, 2), [P.flatten("f"), P.poly("sq", [0, 0, 1], (-0.5, 0.5)),
                                 P.output()])


def test_interval_check_warns_naming_the_layer_and_its_share():
    pool = np.zeros((4, 1, 2, 2), dtype=np.uint8)
    pool[0, 0, 0, 0] = 255  # one input of 16 at 1.0, outside [-0.5, 0.5]
    warnings: list[str] = []
    report = interval_check(square_program(), pool, Log(warn=warnings.append))
    assert report["layers"]["sq"] == {"approximates": True, "outside": 1, "inputs": 16,
                                      "fraction": 1 / 16}
    assert len(warnings) == 1
    assert ("outside their calibrated interval in 1 of 4 held-out frames: sq 6.25e-02 (1 of 16)"
            in warnings[0])


def test_interval_check_reads_at_most_the_interval_frames_and_stays_quiet_inside():
    pool = np.full((INTERVAL_FRAMES + 100, 1, 2, 2), 100, dtype=np.uint8)
    warnings: list[str] = []
    report = interval_check(square_program(), pool, Log(warn=warnings.append))
    assert report["frames"] == INTERVAL_FRAMES and report["frames_outside"] == 0
    assert warnings == [] and interval_warning(report) is None


def test_largest_share_names_the_worst_approximation():
    report = {"layers": {"relu1": {"approximates": True, "fraction": 0.01},
                         "tanh1": {"approximates": True, "fraction": 0.2},
                         "poly1": {"approximates": False, "fraction": 0.9}}}
    assert largest_share(report) == ("tanh1", 0.2)
    assert largest_share({"layers": {}}) is None
