"""What conv2d and dense share: the folded weights and the linear step.

A linear op on an input held as scale * x (shift 0) whose output feeds an activation wanting
t = A y + B computes t directly: W' = W * A / scale, b' = A b + B (no level spent). Its step
runs `kernels.linear` (hoisted BSGS over generalised diagonals) in the form compile chose
for the whole chain. Depth 1. Rotations: those of the chosen `LinearPlan`. Costs: the closed
form of `kernels.linear.count`.
"""

from __future__ import annotations

from abc import abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any, ClassVar

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.kernels import linear
from ciphernav.fhe.kernels.linear import LinearPlan
from ciphernav.fhe.ops.base import Fold, Op, ProgramError, Step
from ciphernav.fhe.packing import Layout
from ciphernav.fhe.tally import Sym, Tally


def fold_weights(op: Op, fold: Fold, nxt: tuple[float, float] | None
                 ) -> tuple[np.ndarray, np.ndarray, Fold]:
    """(W', b') of linear op `op` on an input held as `fold`, and the Fold of its output."""
    if fold.shift != 0.0:
        raise ProgramError(f"{op.name}: input carries an offset; cannot fold")
    a, b = nxt if nxt is not None else (1.0, 0.0)
    w = op.arrays["weight"] * (a / fold.scale)
    bias = op.arrays["bias"] * a + b
    return w, bias, Fold(a, b)


@dataclass(frozen=True, eq=False, kw_only=True)
class LinearStep(Step):
    """A conv2d or dense layer: folded `weights` until laid out, then its `linear` form."""

    kind: ClassVar[str] = "linear"
    weights: tuple[np.ndarray, np.ndarray] | None
    linear: LinearPlan | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if (self.weights is None) == (self.linear is None):
            raise ProgramError("a linear step holds either its weights or its laid-out form")

    @abstractmethod
    def forms(self, layout: Layout, generic_only: bool, max_keys: int) -> list[LinearPlan]:
        """Every form of the layer on input `layout` (`generic_only`: periodic outputs only;
        `max_keys` as in `kernels.linear.prepare`)."""

    def lay_out(self, layout: Layout, plans: Iterator[LinearPlan]) -> tuple[Step, Layout]:
        plan = next(plans)
        return replace(self, weights=None, linear=plan), plan.map.out

    def _plan(self) -> LinearPlan:
        if self.linear is None:
            raise ProgramError("the linear step has not been laid out (compile it first)")
        return self.linear

    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        return linear.apply(ctx, self._plan(), cts, cache)

    def rotations(self) -> set[int]:
        return self._plan().rotations()

    def costs(self, tally: Tally, cts: list[Sym]) -> list[Sym]:
        return linear.count(tally, self._plan(), cts)

    def prepare(self, ctx: Context, level: int) -> int:
        return linear.prepare_plaintexts(ctx, self._plan(), level)

    def summary(self) -> dict[str, Any]:
        plan = self._plan()
        return {**plan.cost(), "out_ciphertexts": plan.map.out.num_cts}
