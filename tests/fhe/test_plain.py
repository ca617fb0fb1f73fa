import warnings

import numpy as np
import pytest

from ciphernav.fhe import plain, polys
from ciphernav.fhe import program as P
from ciphernav.fhe.ops import RULES
from ciphernav.fhe.ops.conv2d import correlate


def test_conv2d_matches_direct_sum():
    rng = np.random.default_rng(1)
    x, w, b = rng.normal(size=(2, 7, 9)), rng.normal(size=(3, 2, 3, 2)), rng.normal(size=3)
    y = correlate(x, w, b, (2, 1), (1, 0))
    xp = np.pad(x, ((0, 0), (1, 1), (0, 0)))
    for o, i, j in [(0, 0, 0), (2, 3, 7), (1, 2, 4)]:
        ref = b[o] + np.sum(w[o] * xp[:, 2 * i: 2 * i + 3, j: j + 2])
        assert y[o, i, j] == pytest.approx(ref)


def test_poly_and_relu_use_the_stated_polynomials():
    x = np.linspace(-1.5, 1.5, 31)
    op = P.poly("t", list(polys.TANH_PAPER), (-2, 2))
    y, out = RULES["poly"].plain(op, x)
    assert np.allclose(y, polys.eval_power(polys.TANH_PAPER, x)) and out == 0
    st = [list(polys.cheon_f(3))]
    r, out = RULES["relu_compare"].plain(P.relu_compare("r", 2.0, st), x)
    assert np.allclose(r, x * (1 + polys.compose_sign(st, x / 2)) / 2) and out == 0


def test_out_of_interval_inputs_are_counted_and_warned():
    prog = P.Program((4,), [P.poly("sq", [0, 0, 1], (-1, 1)), P.output()])
    with pytest.warns(RuntimeWarning, match="sq: 2"):
        res = plain.run(prog, np.array([0.5, -2.0, 3.0, 0.0]))
    assert res.out_of_range == {"sq": 2}


def test_interval_report_sums_outside_inputs_over_frames():
    prog = P.Program((3,), [P.poly("sq", [0, 0, 1], (-1, 1)),
                            P.relu_compare("r", 2.0, [list(polys.cheon_f(3))]), P.output()])
    frames = np.array([[0.5, -2.0, 3.0], [0.0, 0.1, 0.2]])
    rep = plain.interval_report(prog, frames)
    assert rep["frames"] == 2 and rep["frames_outside"] == 1
    assert rep["layers"]["sq"] == {"approximates": True, "outside": 2, "inputs": 6,
                                   "fraction": pytest.approx(1 / 3)}
    # the squares 4 and 9 of the first frame exceed the comparator's scale 2
    assert rep["layers"]["r"] == {"approximates": True, "outside": 2, "inputs": 6,
                                  "fraction": pytest.approx(1 / 3)}


def test_a_trained_polynomial_outside_its_interval_is_counted_but_not_warned():
    prog = P.Program((2,), [P.poly("quad", [0, 0, 1], (-1, 1), max_error=0.0), P.output()])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = plain.run(prog, np.array([3.0, 0.0]))
    assert res.out_of_range == {"quad": 1} and res.output[0] == 9.0
    rep = plain.interval_report(prog, np.array([[3.0, 0.0]]))
    assert rep["frames_outside"] == 0 and rep["layers"]["quad"]["approximates"] is False
