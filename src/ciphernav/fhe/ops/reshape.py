"""flatten / reshape: a change of logical shape, free in the encrypted run.

``flatten`` makes a vector (channel-major, as torch); ``reshape`` takes ``shape`` (same number
of values). Oracle: numpy's reshape. Encrypted: a `ReshapeStep` that moves no value; the new
shape only relabels the layout, and the next linear op reads it through its diagonals (the
paper's "Flattening layer", there a masked product and rotate-and-sum, here folded into the
next layer's weights).
Depth 0. Rotations: none.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.ops.base import Fold, Op, OpRule, ProgramError, Step, need_attr
from ciphernav.fhe.packing import Layout


def flatten(name: str) -> Op:
    """Flatten to a vector (channel-major, as torch)."""
    return Op(FlattenRule.kind, name)


def reshape(name: str, shape: tuple[int, ...]) -> Op:
    """Reshape to `shape` (same number of values)."""
    return Op(ReshapeRule.kind, name, {"shape": [int(s) for s in shape]})


@dataclass(frozen=True, eq=False, kw_only=True)
class ReshapeStep(Step):
    """The ciphertexts as they are, their layout seen as `shape`."""

    kind: ClassVar[str] = "reshape"
    shape: tuple[int, ...]

    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        return cts

    def relayout(self, layout: Layout) -> Layout:
        return layout.reshaped(self.shape)


class _ShapeRule(OpRule):
    reshapes: ClassVar[bool] = True

    def compile(self, op: Op, index: int, out_shape: tuple[int, ...], fold: Fold,
                nxt: tuple[float, float] | None) -> tuple[list[Step], Fold]:
        return [ReshapeStep(op=index, depth=0, shape=out_shape)], fold


class FlattenRule(_ShapeRule):
    """The flatten kind."""

    kind: ClassVar[str] = "flatten"

    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        return (int(np.prod(shape)),)

    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        return x.reshape(-1), None


class ReshapeRule(_ShapeRule):
    """The reshape kind."""

    kind: ClassVar[str] = "reshape"

    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        new = tuple(int(s) for s in need_attr(op, "shape"))
        if int(np.prod(new)) != int(np.prod(shape)):
            raise ProgramError(f"reshape {op.name!r}: {shape} -> {new} changes the size")
        return new

    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        return x.reshape(op.attrs["shape"]), None


FLATTEN = FlattenRule()
RESHAPE = ReshapeRule()
