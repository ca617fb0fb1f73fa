import numpy as np
import pytest

from ciphernav.fhe import polys


def test_tanh_paper_polynomial_relative_error_on_2000_points():
    x = np.linspace(-2, 2, 2000)
    x = x[x != 0]
    rel = np.abs(polys.eval_power(polys.TANH_PAPER, x) - np.tanh(x)) / np.abs(np.tanh(x))
    assert rel.max() < 0.0125
    assert rel.mean() < 0.004


def test_cheon_f_is_odd_and_fixes_plus_minus_one():
    for n in (1, 2, 3, 4):
        f = polys.cheon_f(n)
        assert np.allclose(f[::2], 0)
        assert polys.eval_power(f, np.array([1.0, -1.0])) == pytest.approx([1.0, -1.0])


def test_comparator_accuracy_away_from_zero():
    t = np.concatenate([np.linspace(-1, -1 / 16, 1000), np.linspace(1 / 16, 1, 1000)])
    stages = [polys.cheon_g(3)] * 2 + [polys.cheon_f(3)] * 2
    assert np.abs(polys.compose_sign(stages, t) - np.sign(t)).max() < 1e-6
    assert polys.stages_depth(stages) == 12


def test_choose_comparator_meets_target_at_least_depth():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 1, 5000)
    s = float(np.abs(x).max()) * 1.1
    tight = polys.choose_comparator(x, s, target_mae=1e-3)
    loose = polys.choose_comparator(x, s, target_mae=2e-2)
    assert tight.mae <= 1e-3 and loose.mae <= 2e-2
    assert loose.depth <= tight.depth
    with pytest.raises(ValueError):
        polys.choose_comparator(x, s, target_mae=1e-12, max_depth=6)


def test_power_to_unit_chebyshev_matches_power_basis():
    c = [0.1, -0.5, 0.25, 0.03]
    t = np.linspace(-1, 1, 101)
    u = (t * 6 + 2) / 2  # interval [-2, 4]
    cheb = polys.power_to_unit_chebyshev(c, -2, 4)
    assert np.allclose(np.polynomial.chebyshev.chebval(t, cheb), polys.eval_power(c, u))


def test_fit_chebyshev_reports_its_error():
    coeffs, err = polys.fit_chebyshev(np.tanh, -4, 4, 21)
    assert err < 1e-3
    assert len(coeffs) == 22
