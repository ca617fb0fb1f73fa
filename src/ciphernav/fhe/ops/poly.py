"""poly: a polynomial activation y = p(u), u = input_scale * x.

Data: ``coeffs`` in the ``power`` basis (p(u) = sum c_k u^k) or the ``chebyshev`` basis on
``interval`` [a, b] (p(u) = sum c_k T_k((2u - a - b) / (b - a))); ``interval`` is where p is
valid (in u), ``replaces`` names the activation it stands for (the paper's "Activation
functions": its degree-7 tanh on [-2, 2], Fig. `rel_err`) and ``max_error`` is its error
there (0: a polynomial trained in place, the function itself).

Oracle: p(u); inputs with u outside [a, b] are counted.

Encrypted: after the input normalisation (folded into the linear op before, else an
`ops.activation.AffineStep`),
- a quadratic a u^2 + b u + c (power basis) is completed to sgn(a) t^2 + c - b^2 / 4a with
  t = sqrt|a| (u + b / 2a): a `SquareStep`, depth 1, one ciphertext product;
- any other p takes t = (2u - a - b) / (b - a) in [-1, 1] and p in the Chebyshev basis in t:
  a `PolyStep` by `kernels.activations.eval_chebyshev`, depth ceil(log2(deg + 1)).
Rotations: none.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ciphernav.fhe import polys
from ciphernav.fhe.backend import Context
from ciphernav.fhe.kernels import activations
from ciphernav.fhe.ops.activation import renormalise
from ciphernav.fhe.ops.base import Fold, Op, OpRule, ProgramError, Step, need_attr

KIND = "poly"
BASES = ("power", "chebyshev")

#: the functions a poly may name in ``replaces``, exactly (`fhe.plain.run_exact`)
EXACT: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "relu": lambda v: np.maximum(v, 0.0), "tanh": np.tanh,
    "sigmoid": lambda v: 1 / (1 + np.exp(-v)), "square": np.square}


def poly(name: str, coeffs: list[float], interval: tuple[float, float], basis: str = "power",
         input_scale: float = 1.0, replaces: str = "", max_error: float = float("nan"),
         input_range: tuple[float, float] | None = None) -> Op:
    """A polynomial activation y = p(input_scale * x) valid on `interval` (in u)."""
    return Op(KIND, name, {"coeffs": [float(c) for c in coeffs], "basis": basis,
                           "interval": [float(interval[0]), float(interval[1])],
                           "input_scale": float(input_scale), "replaces": replaces,
                           "max_error": float(max_error)}, {}, input_range)


def quadratic(op: Op) -> tuple[float, float, float] | None:
    """(a, b, c) if op is a poly a u^2 + b u + c (power basis, a != 0), else None."""
    if op.attrs["basis"] != "power":
        return None
    c = polys.trim(np.asarray(op.attrs["coeffs"], float))
    if len(c) != 3 or c[2] == 0:
        return None
    return float(c[2]), float(c[1]), float(c[0])


def unit_coeffs(op: Op) -> np.ndarray:
    """p in the Chebyshev basis in t = (2u - a - b) / (b - a)."""
    a, b = op.attrs["interval"]
    c = np.asarray(op.attrs["coeffs"], float)
    if op.attrs["basis"] == "chebyshev":
        return polys.trim(c)
    return polys.trim(polys.power_to_unit_chebyshev(c, a, b))


@dataclass(frozen=True, eq=False, kw_only=True)
class SquareStep(Step):
    """sign * c^2 + const on every ciphertext (a completed square)."""

    kind: ClassVar[str] = "square"
    sign: float
    const: float

    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        sq = [ctx.square(c) for c in cts]
        return [ctx.add_scalar(c if self.sign > 0 else ctx.negate(c), self.const) for c in sq]


@dataclass(frozen=True, eq=False, kw_only=True)
class PolyStep(Step):
    """sum_k coeffs[k] T_k(t) on every ciphertext holding t."""

    kind: ClassVar[str] = "poly"
    coeffs: np.ndarray

    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        return [activations.eval_chebyshev(ctx, c, self.coeffs) for c in cts]


class PolyRule(OpRule):
    """The poly kind."""

    kind: ClassVar[str] = KIND

    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        coeffs, (a, b) = need_attr(op, "coeffs"), need_attr(op, "interval")
        if need_attr(op, "basis") not in BASES or not coeffs or not a < b:
            raise ProgramError(f"poly {op.name!r}: needs basis power|chebyshev, coefficients "
                               "and an interval a < b")
        if not np.all(np.isfinite(coeffs)) or need_attr(op, "input_scale") == 0:
            raise ProgramError(f"poly {op.name!r}: non-finite coefficients or zero input scale")
        return shape

    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        a, b = op.attrs["interval"]
        u = op.attrs["input_scale"] * x
        outside = int(np.count_nonzero((u < a) | (u > b)))
        coeffs = np.asarray(op.attrs["coeffs"], float)
        if op.attrs["basis"] == "power":
            return polys.eval_power(coeffs, u), outside
        return np.polynomial.chebyshev.chebval((2 * u - a - b) / (b - a), coeffs), outside

    def exact(self, op: Op, x: np.ndarray) -> np.ndarray:
        fn = EXACT.get(op.attrs.get("replaces", ""))
        return fn(x) if fn is not None else self.plain(op, x)[0]

    def approximates(self, op: Op) -> bool:
        return op.attrs["max_error"] != 0.0

    def norm(self, op: Op) -> tuple[float, float]:
        """A quadratic: t = sqrt|a| (u + b / 2a); any other p: t = (2u - lo - hi) / (hi - lo)."""
        s = op.attrs["input_scale"]
        quad = quadratic(op)
        if quad is not None:
            a, b, _ = quad
            r = np.sqrt(abs(a))
            return r * s, r * b / (2 * a)
        lo, hi = op.attrs["interval"]
        return 2.0 * s / (hi - lo), -(lo + hi) / (hi - lo)

    def compile(self, op: Op, index: int, out_shape: tuple[int, ...], fold: Fold,
                nxt: tuple[float, float] | None) -> tuple[list[Step], Fold]:
        steps = renormalise(fold, self.norm(op))
        quad = quadratic(op)
        if quad is not None:
            qa, qb, qc = quad
            steps.append(SquareStep(op=index, depth=1, sign=np.sign(qa),
                                    const=qc - qb * qb / (4 * qa)))
        else:
            c = unit_coeffs(op)
            steps.append(PolyStep(op=index, depth=activations.chebyshev_depth(c), coeffs=c))
        return steps, Fold(1.0, 0.0)


RULE = PolyRule()
