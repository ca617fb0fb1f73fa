"""What poly and relu_compare share: the affine step that brings their input to t in [-1, 1].

An activation wants its input as t = A x + B (`OpRule.norm`). Usually the linear op before it
folded that map into its weights; where the input arrives as scale * x + shift instead (two
activations in a row, or an activation first), an affine step maps it:
t = (A / scale) c + (B - A shift / scale) for the ciphertext c.
Depth 1 (0 when A / scale = 1: an addition only). Rotations: none.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.ops.base import Fold, Step


@dataclass(frozen=True, eq=False, kw_only=True)
class AffineStep(Step):
    """c -> scale * c + shift on every ciphertext."""

    kind: ClassVar[str] = "affine"
    scale: float
    shift: float

    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        a, b = self.scale, self.shift
        return [ctx.add_scalar(ctx.mult_scalar(c, a) if a != 1.0 else c, b) for c in cts]


def renormalise(fold: Fold, norm: tuple[float, float]) -> list[Step]:
    """The affine step from an input held as `fold` to t = A x + B (`norm`); none if equal."""
    a, b = norm
    alpha, beta = fold.scale, fold.shift
    if np.isclose(alpha, a, rtol=1e-12) and np.isclose(beta, b, atol=1e-12):
        return []
    ra, rb = a / alpha, b - a * beta / alpha
    return [AffineStep(op=None, depth=0 if ra == 1.0 else 1, scale=ra, shift=rb)]
