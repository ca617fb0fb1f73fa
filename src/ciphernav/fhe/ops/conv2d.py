"""conv2d: y = conv2d(x, weight, bias, stride, padding), cross-correlation as torch.

Data: weight [Cout, Cin, kh, kw], bias [Cout], stride (sh, sw), padding (ph, pw); BatchNorm
already folded in (`export.fold`). Input (Cin, H, W), output (Cout, Ho, Wo) with
Ho = (H + 2 ph - kh) // sh + 1, Wo likewise.

Oracle: y[o,i,j] = b[o] + sum_{c,di,dj} w[o,c,di,dj] x[c, i*sh+di-ph, j*sw+dj-pw] (zero padding).

Encrypted: one `ops.linear.LinearStep` running `kernels.conv.plan_conv` on the packed canvas
layout, a sparse linear map whose diagonals are the distinct input offsets, evaluated by
hoisted BSGS. (The paper's "Convolutional Layer" computes it in the Fourier domain, its eq.
`convolution`: `kernels.conv_hft`, measured against this kernel by bench/conv.py.)
Depth 1. Rotations: |baby| + out_cts * |giant| (see kernels.linear).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ciphernav.fhe.kernels.conv import plan_conv
from ciphernav.fhe.kernels.linear import LinearPlan
from ciphernav.fhe.ops.base import Fold, Op, OpRule, ProgramError, Step, need_array, need_attr
from ciphernav.fhe.ops.linear import LinearStep, fold_weights
from ciphernav.fhe.packing import Layout

KIND = "conv2d"


def conv2d(name: str, weight: np.ndarray, bias: np.ndarray, stride: int | tuple[int, int] = 1,
           padding: int | tuple[int, int] = 0,
           input_range: tuple[float, float] | None = None) -> Op:
    """A conv2d op (cross-correlation, as torch)."""
    s = (stride, stride) if isinstance(stride, int) else tuple(stride)
    p = (padding, padding) if isinstance(padding, int) else tuple(padding)
    return Op(KIND, name, {"stride": list(s), "padding": list(p)},
              {"weight": np.asarray(weight, float), "bias": np.asarray(bias, float)},
              input_range)


def correlate(x: np.ndarray, weight: np.ndarray, bias: np.ndarray, stride: tuple[int, int],
              padding: tuple[int, int]) -> np.ndarray:
    """Cross-correlation, as torch.

    y[o,i,j] = b[o] + sum_{c,di,dj} w[o,c,di,dj] x[c, i*sh+di-ph, j*sw+dj-pw] (zero padding).
    """
    (sh, sw), (ph, pw) = stride, padding
    xp = np.pad(x, ((0, 0), (ph, ph), (pw, pw)))
    cout, cin, kh, kw = weight.shape
    ho = (xp.shape[1] - kh) // sh + 1
    wo = (xp.shape[2] - kw) // sw + 1
    y = np.zeros((cout, ho, wo))
    for di in range(kh):
        for dj in range(kw):
            patch = xp[:, di: di + sh * (ho - 1) + 1: sh, dj: dj + sw * (wo - 1) + 1: sw]
            y += np.einsum("oc,chw->ohw", weight[:, :, di, dj], patch)
    return y + bias[:, None, None]


def _geometry(op: Op) -> tuple[tuple[int, int], tuple[int, int]]:
    return tuple(need_attr(op, "stride")), tuple(need_attr(op, "padding"))


@dataclass(frozen=True, eq=False, kw_only=True)
class ConvStep(LinearStep):
    """A convolution on the packed canvas (one form: `kernels.conv.plan_conv`)."""

    stride: tuple[int, int]
    padding: tuple[int, int]

    def forms(self, layout: Layout, generic_only: bool, max_keys: int) -> list[LinearPlan]:
        if self.weights is None:
            raise ProgramError("the linear step is laid out already: its weights are gone")
        w, b = self.weights
        return [plan_conv(layout, w, b, self.stride, self.padding, max_keys)]


class Conv2dRule(OpRule):
    """The conv2d kind."""

    kind: ClassVar[str] = KIND

    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        w, b = need_array(op, "weight", 4), need_array(op, "bias", 1)
        if len(shape) != 3 or w.shape[1] != shape[0] or b.shape[0] != w.shape[0]:
            raise ProgramError(f"conv2d {op.name!r}: weight {w.shape} / bias {b.shape} do not "
                               f"fit input {shape}")
        (sh, sw), (ph, pw) = _geometry(op)
        if sh < 1 or sw < 1 or ph < 0 or pw < 0:
            raise ProgramError(f"conv2d {op.name!r}: bad stride/padding")
        ho = (shape[1] + 2 * ph - w.shape[2]) // sh + 1
        wo = (shape[2] + 2 * pw - w.shape[3]) // sw + 1
        if ho < 1 or wo < 1:
            raise ProgramError(f"conv2d {op.name!r}: kernel larger than input {shape}")
        return (w.shape[0], ho, wo)

    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        stride, padding = _geometry(op)
        return correlate(x, op.arrays["weight"], op.arrays["bias"], stride, padding), None

    def compile(self, op: Op, index: int, out_shape: tuple[int, ...], fold: Fold,
                nxt: tuple[float, float] | None) -> tuple[list[Step], Fold]:
        w, b, out = fold_weights(op, fold, nxt)
        stride, padding = _geometry(op)
        return [ConvStep(op=index, depth=1, weights=(w, b), stride=stride, padding=padding)], out


RULE = Conv2dRule()
