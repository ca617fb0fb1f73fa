"""relu_compare: ReLU as y = x * (1 + S(x / scale)) / 2 with a composite sign approximation.

Data: ``scale`` (the largest |x| seen on calibration data times a margin) and ``stages``, the
power-basis coefficient lists on [-1, 1] of S = P_k o ... o P_1 (Cheon, Kim, Kim and Lee's f/g
polynomials, ePrint 2019/1234: the paper's CompG in its "Activation functions").

Oracle: `polys.relu_by_comparator`; inputs with |x / scale| > 1 are counted.

Encrypted: the input arrives as t = x / scale (folded into the linear op before, else an
`ops.activation.AffineStep`); a `ReluStep` computes t * (1 + S(t)) / 2 = ReLU(x) / scale by
`kernels.activations.eval_relu`, the 1/2 and the 1 folded into the last stage. The output is
left at scale 1 / scale, which the next linear op folds into its weights or the client undoes.
Depth: the stages' Chebyshev depths + 1 (`activations.relu_depth`). Rotations: none.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ciphernav.fhe import polys
from ciphernav.fhe.backend import Context
from ciphernav.fhe.kernels import activations
from ciphernav.fhe.ops.activation import renormalise
from ciphernav.fhe.ops.base import Fold, Op, OpRule, ProgramError, Step, need_attr

KIND = "relu_compare"


def relu_compare(name: str, scale: float, stages: list[list[float]],
                 input_range: tuple[float, float] | None = None) -> Op:
    """ReLU as x * (1 + S(x / scale)) / 2 with S the composite sign approximation."""
    return Op(KIND, name, {"scale": float(scale),
                           "stages": [[float(c) for c in s] for s in stages]},
              {}, input_range)


@dataclass(frozen=True, eq=False, kw_only=True)
class ReluStep(Step):
    """t * (1 + S(t)) / 2 on every ciphertext, `stages` from `relu_stages_chebyshev`."""

    kind: ClassVar[str] = "relu"
    stages: list[np.ndarray]

    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        return [activations.eval_relu(ctx, c, self.stages) for c in cts]


class ReluCompareRule(OpRule):
    """The relu_compare kind."""

    kind: ClassVar[str] = KIND

    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        stages = need_attr(op, "stages")
        if need_attr(op, "scale") <= 0 or not stages or not all(len(s) >= 2 for s in stages):
            raise ProgramError(f"relu_compare {op.name!r}: needs scale > 0 and comparator stages")
        return shape

    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        s = op.attrs["scale"]
        outside = int(np.count_nonzero(np.abs(x) > s))
        return polys.relu_by_comparator(x, s, op.attrs["stages"]), outside

    def exact(self, op: Op, x: np.ndarray) -> np.ndarray:
        return np.maximum(x, 0.0)

    def approximates(self, op: Op) -> bool:
        return True

    def norm(self, op: Op) -> tuple[float, float]:
        """t = x / scale."""
        return 1.0 / op.attrs["scale"], 0.0

    def compile(self, op: Op, index: int, out_shape: tuple[int, ...], fold: Fold,
                nxt: tuple[float, float] | None) -> tuple[list[Step], Fold]:
        stages = op.attrs["stages"]
        steps = renormalise(fold, self.norm(op))
        steps.append(ReluStep(op=index, depth=activations.relu_depth(stages),
                              stages=activations.relu_stages_chebyshev(stages)))
        return steps, Fold(1.0 / op.attrs["scale"], 0.0)


RULE = ReluCompareRule()
