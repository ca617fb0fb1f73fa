"""output: the end of every Program; the values the client decrypts.

No data. Oracle: the input as it is. Encrypted: no step; the client decodes the last step's
ciphertexts with this op's entry of `Plan.decode` (layout, and the scale a relu_compare or a
folded normalisation left on them).
Depth 0. Rotations: none.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from ciphernav.fhe.ops.base import Fold, Op, OpRule, Step

KIND = "output"


def output(name: str = "output") -> Op:
    """The end of the Program."""
    return Op(KIND, name)


class OutputRule(OpRule):
    """The output kind."""

    kind: ClassVar[str] = KIND
    ends_program: ClassVar[bool] = True

    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        return shape

    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        return x, None

    def compile(self, op: Op, index: int, out_shape: tuple[int, ...], fold: Fold,
                nxt: tuple[float, float] | None) -> tuple[list[Step], Fold]:
        return [], fold


RULE = OutputRule()
