import numpy as np
import pytest

from ciphernav.fhe import polys
from ciphernav.fhe.kernels import activations

T = np.linspace(-1, 1, 2048)


def _run(ctx, keys, fn):
    ct = ctx.encrypt(keys.public, T[: ctx.slots])
    out = fn(ct)
    return ctx.decrypt(keys.secret, out), ctx.level(out) - ctx.level(ct)


@pytest.mark.parametrize("degree", [2, 3, 7, 8])
def test_chebyshev_series_matches_numpy_at_optimal_depth(tiny_context, degree):
    ctx, keys = tiny_context
    c = np.random.default_rng(degree).normal(size=degree + 1) / degree
    got, used = _run(ctx, keys, lambda ct: activations.eval_chebyshev(ctx, ct, c))
    assert np.abs(got - np.polynomial.chebyshev.chebval(T, c)).max() < 1e-5
    assert activations.chebyshev_depth(c) == polys.depth_of_degree(degree)
    assert used <= polys.depth_of_degree(degree)


def test_paper_tanh_on_unit_variable(tiny_context):
    ctx, keys = tiny_context
    c = polys.power_to_unit_chebyshev(polys.TANH_PAPER, -2, 2)
    got, _ = _run(ctx, keys, lambda ct: activations.eval_chebyshev(ctx, ct, c))
    assert np.abs(got - polys.eval_power(polys.TANH_PAPER, 2 * T)).max() < 1e-5


def test_encrypted_relu_matches_the_comparator_oracle(tiny_context):
    ctx, keys = tiny_context
    stages = [polys.cheon_g(3), polys.cheon_f(3)]
    cheb = activations.relu_stages_chebyshev(stages)
    assert activations.relu_depth(stages) == 7
    got, used = _run(ctx, keys, lambda ct: activations.eval_relu(ctx, ct, cheb))
    want = polys.relu_by_comparator(T, 1.0, stages)
    assert np.abs(got - want).max() < 1e-4
    assert used <= 7
