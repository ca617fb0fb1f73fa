"""dense: y = W x + b, W of shape [out, in], b [out]; the input must be a vector (flatten first).

Oracle: the matrix product in numpy.

Encrypted (the paper's "Fully-Connected Layer", as a generalised matrix product): one
`ops.linear.LinearStep` whose form `fhe.compile` picks for the whole chain among
`kernels.dense.dense_forms` (hybrid diagonal, block, strided; in a bootstrapped plan the
generic one only: its periodic outputs are what sparse bootstrapping needs). Flatten and
every layout change are folded into the diagonals.
Depth 1. Rotations: ~2 sqrt(m) + log2(n / m) for the hybrid form (see kernels.dense).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ciphernav.fhe.kernels.dense import dense_forms
from ciphernav.fhe.kernels.linear import LinearPlan
from ciphernav.fhe.ops.base import Fold, Op, OpRule, ProgramError, Step, need_array
from ciphernav.fhe.ops.linear import LinearStep, fold_weights
from ciphernav.fhe.packing import Layout

KIND = "dense"


def dense(name: str, weight: np.ndarray, bias: np.ndarray,
          input_range: tuple[float, float] | None = None) -> Op:
    """A dense op: y = W x + b, W of shape [out, in]."""
    return Op(KIND, name, {}, {"weight": np.asarray(weight, float),
                               "bias": np.asarray(bias, float)}, input_range)


@dataclass(frozen=True, eq=False, kw_only=True)
class DenseStep(LinearStep):
    """A dense layer in one of `kernels.dense.dense_forms`."""

    def forms(self, layout: Layout, generic_only: bool, max_keys: int) -> list[LinearPlan]:
        if self.weights is None:
            raise ProgramError("the linear step is laid out already: its weights are gone")
        w, b = self.weights
        return dense_forms(layout, w, b, max_keys)[:1 if generic_only else None]


class DenseRule(OpRule):
    """The dense kind."""

    kind: ClassVar[str] = KIND

    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        w, b = need_array(op, "weight", 2), need_array(op, "bias", 1)
        if len(shape) != 1 or w.shape[1] != shape[0] or b.shape[0] != w.shape[0]:
            raise ProgramError(f"dense {op.name!r}: weight {w.shape} / bias {b.shape} do not fit "
                               f"input {shape} (flatten first)")
        return (w.shape[0],)

    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        return op.arrays["weight"] @ x + op.arrays["bias"], None

    def compile(self, op: Op, index: int, out_shape: tuple[int, ...], fold: Fold,
                nxt: tuple[float, float] | None) -> tuple[list[Step], Fold]:
        w, b, out = fold_weights(op, fold, nxt)
        return [DenseStep(op=index, depth=1, weights=(w, b))], out


RULE = DenseRule()
