import math

import pytest
import torch

from ciphernav.models.poly import (
    TANH7_PAPER,
    PolyActivation,
    lstsq_poly,
    odd_tanh,
    paper_tanh7,
    quadratic_relu,
    range_penalty,
)


def test_polynomial_is_evaluated_in_the_power_basis():
    p = PolyActivation([1.0, -2.0, 3.0], (-1, 1), learnable=False).eval()
    x = torch.tensor([-1.0, 0.0, 0.5, 2.0])
    assert torch.allclose(p(x), 1 - 2 * x + 3 * x**2)
    assert p.degree == 2 and p.depth == 1


def test_odd_polynomial_ignores_even_coefficients():
    p = PolyActivation([5.0, 1.0, 7.0, 2.0], (-1, 1), odd=True).eval()
    x = torch.tensor([0.3, -0.7])
    assert torch.allclose(p(x), x + 2 * x**3)
    assert p.spec()["coeffs"] == [0.0, 1.0, 0.0, 2.0]
    assert p.depth == 2


def test_paper_tanh7_approximates_tanh_on_its_interval():
    p = paper_tanh7().eval()
    x = torch.linspace(-2, 2, 2001)
    assert (p(x) - torch.tanh(x)).abs().max() < 0.02
    assert p.spec()["coeffs"] == pytest.approx(list(TANH7_PAPER))
    assert p.depth == 3


def test_range_penalty_is_the_mean_squared_excess_outside_the_interval():
    net = torch.nn.Sequential(PolyActivation([0.0, 1.0], (-1, 1)))
    net.train()
    net(torch.tensor([0.0, 2.0, -3.0, 0.5]))
    assert float(range_penalty(net)) == pytest.approx((1.0 + 4.0) / 4)
    act = net[0]
    assert act.fraction_outside() == pytest.approx(0.5)
    assert act.observed.tolist() == [-3.0, 2.0]


def test_observed_range_is_not_updated_in_eval_mode_unless_tracking():
    act = PolyActivation([0.0, 1.0], (-1, 1)).eval()
    act(torch.tensor([5.0]))
    assert math.isinf(float(act.observed[0]))
    act.track = True
    act(torch.tensor([5.0]))
    assert act.observed.tolist() == [5.0, 5.0]


def test_initial_fits_match_least_squares():
    q = quadratic_relu(4.0)
    # relu(x) ~ 3r/32 + x/2 + 15 x^2 / (32 r) on [-r, r]
    assert q.coeffs.tolist() == pytest.approx([3 * 4 / 32, 0.5, 15 / (32 * 4)], abs=1e-3)
    t = odd_tanh(3, 2.0)
    assert t.coeffs[0] == 0 and t.coeffs[2] == 0
    assert lstsq_poly(lambda x: x**3, 3, -1, 1) == pytest.approx([0, 0, 0, 1], abs=1e-9)


def test_even_degree_odd_polynomial_and_bad_interval_are_refused():
    with pytest.raises(ValueError, match="odd degree"):
        odd_tanh(4)
    with pytest.raises(ValueError, match="lo < hi"):
        PolyActivation([0.0, 1.0], (1, -1))
