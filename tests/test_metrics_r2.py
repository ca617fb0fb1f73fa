"""ciphernav.metrics.r2: scikit-learn's R2 with uniform_average over output columns."""

from __future__ import annotations

import numpy as np
import pytest

from ciphernav.metrics import r2


def test_r2_is_the_mean_of_the_per_column_values():
    y = np.array([[1.0, 0.0], [2.0, 1.0], [3.0, 2.0]])
    p = np.array([[1.5, 0.0], [2.0, 0.0], [2.5, 2.0]])
    # column 0: ss_res 0.5, ss_tot 2 -> 0.75; column 1: ss_res 1, ss_tot 2 -> 0.5
    assert r2(y, p) == pytest.approx((0.75 + 0.5) / 2)
    assert r2(y, y) == 1.0


def test_r2_weighs_a_narrow_column_as_much_as_a_wide_one():
    rng = np.random.default_rng(0)
    y = rng.normal(0, [1.0, 0.1], (200, 2))
    p = y + rng.normal(0, 0.05, (200, 2))  # the same absolute error on both columns
    per_column = [r2(y[:, j], p[:, j]) for j in range(2)]
    pooled = 1 - np.sum((y - p) ** 2) / np.sum((y - y.mean(axis=0)) ** 2)
    assert r2(y, p) == pytest.approx(np.mean(per_column))
    assert r2(y, p) < pooled - 0.05


def test_r2_of_one_column_given_flat():
    y = np.array([1.0, 2.0, 3.0])
    assert r2(y, np.array([1.0, 2.0, 4.0])) == pytest.approx(0.5)


def test_r2_of_a_constant_column_is_one_when_exact_else_zero():
    y = np.array([[1.0], [1.0]])
    assert r2(y, y) == 1.0
    assert r2(y, np.array([[1.0], [0.0]])) == 0.0


def test_r2_of_arrays_whose_shapes_differ_is_refused():
    with pytest.raises(ValueError, match="shapes differ"):
        r2(np.zeros((3, 2)), np.zeros(6))
