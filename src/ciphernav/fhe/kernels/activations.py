"""Activations on ciphertexts holding a normalised variable t in [-1, 1].

`eval_chebyshev` evaluates p(t) = sum_k c_k T_k(t) at the optimal depth ceil(log2(d + 1)) by
Chebyshev division: with m the largest power of two <= d, p = r + T_m * q where
q_0 = c_m, q_j = 2 c_{m+j} and r = c_{<m} - sum_j c_{m+j} T_{m-j} (from
2 T_m T_j = T_{m+j} + T_{m-j}); r and q have degree < m and are evaluated recursively, the
powers T_{2^j} come from T_{2k} = 2 T_k^2 - 1 (no scalar multiplication, so no extra level),
and scalars only multiply degree-1 leaves. Rotations: none. Ciphertext products: about d.

`eval_relu`: ReLU(x) / s = t * (1 + S(t)) / 2 with t = x / s and S = P_k o ... o P_1 the
composite sign approximation (Cheon et al. 2019, the paper's CompG). The 1/2 and the 1 are
folded into the last stage's coefficients; depth = sum of stage depths + 1.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ciphernav.fhe import polys
from ciphernav.fhe.backend import Context

Value = Any  # a ciphertext or a float constant


def chebyshev_depth(coeffs: polys.Coeffs) -> int:
    """Depth of `eval_chebyshev` for these coefficients."""
    return polys.depth_of_degree(len(polys.trim(np.asarray(coeffs, float))) - 1)


def relu_stages_chebyshev(stages: Sequence[polys.Coeffs]) -> list[np.ndarray]:
    """Power-basis sign stages as Chebyshev stages, the last one mapped to (1 + S) / 2."""
    cheb = [np.polynomial.chebyshev.poly2cheb(np.asarray(s, float)) for s in stages]
    last = 0.5 * cheb[-1]
    last[0] += 0.5
    cheb[-1] = last
    return [polys.trim(c) for c in cheb]


def relu_depth(stages: Sequence[polys.Coeffs]) -> int:
    """Depth of `eval_relu`: the stages plus the final product with t."""
    return sum(chebyshev_depth(c) for c in relu_stages_chebyshev(stages)) + 1


class _Powers:
    """T_{2^j}(t) computed once each: T_1 = t, T_{2k} = 2 T_k^2 - 1."""

    def __init__(self, ctx: Context, t: Any):
        self.ctx = ctx
        self.t = {1: ctx.rescale(t)}

    def get(self, m: int) -> Any:
        # each power is rescaled once here, not inside every product that uses it
        if m not in self.t:
            half = self.get(m // 2)
            sq = self.ctx.square(half)
            self.t[m] = self.ctx.rescale(self.ctx.add_scalar(self.ctx.add(sq, sq), -1.0))
        return self.t[m]


def _eval(ctx: Context, pw: _Powers, c: np.ndarray) -> Value:
    c = polys.trim(c)
    d = len(c) - 1
    if d == 0:
        return float(c[0])
    if d == 1:
        lin = ctx.mult_scalar(pw.get(1), c[1])
        return ctx.add_scalar(lin, c[0]) if c[0] else lin
    m = 1 << (int(d).bit_length() - 1)
    q = np.zeros(d - m + 1)
    q[0] = c[m]
    q[1:] = 2.0 * c[m + 1:]
    r = c[:m].copy()
    for j in range(1, d - m + 1):
        r[m - j] -= c[m + j]
    qv, rv = _eval(ctx, pw, q), _eval(ctx, pw, r)
    tm = pw.get(m)
    prod = ctx.mult_scalar(tm, qv) if isinstance(qv, float) else ctx.mult(tm, qv)
    if isinstance(rv, float):
        return ctx.add_scalar(prod, rv) if rv else prod
    return ctx.add(prod, rv)


def eval_chebyshev(ctx: Context, t: Any, coeffs: polys.Coeffs) -> Any:
    """p(t) = sum_k coeffs[k] T_k(t) for t in [-1, 1]; depth ceil(log2(deg + 1))."""
    out = _eval(ctx, _Powers(ctx, t), np.asarray(coeffs, float))
    if isinstance(out, float):
        return ctx.add_scalar(ctx.mult_scalar(t, 0.0), out)
    return out


def eval_relu(ctx: Context, t: Any, stages_cheb: Sequence[np.ndarray]) -> Any:
    """t * (1 + S(t)) / 2 with `stages_cheb` from `relu_stages_chebyshev`."""
    t = ctx.rescale(t)
    h = t
    for stage in stages_cheb:
        h = eval_chebyshev(ctx, h, stage)
    return ctx.mult(t, h)
