"""Packed 2-D convolution as a sparse linear map on the canvas layout.

y[o,i,j] = b[o] + sum_{c,di,dj} w[o,c,di,dj] x[c, i*s+di-p, j*s+dj-p] (cross-correlation).
With the input on a canvas (row pitch R0, step t) and output channel o at base[o] with step
t*s, every term is the input rotated by d = base[c] - base[o] + (di*R0 + dj)*t times a
plaintext holding w[o,c,di,dj] at o's output slots: the stride is a mask folded into those
plaintexts, and s*s output channels share each block (packing.conv_output_layout). The
distinct offsets d are the diagonals, evaluated by hoisted BSGS (kernels.linear); for the
first layer (one input channel replicated per block) that is (kh + s - 1) * (kw + s - 1)
diagonals for s*s*blocks output channels per ciphertext.
Depth 1. Rotations: |baby| + out_cts * |giant| (see kernels.linear).
"""

from __future__ import annotations

import numpy as np

from ciphernav.fhe.kernels.linear import LinearPlan, prepare
from ciphernav.fhe.packing import Layout, conv_map


def plan_conv(inp: Layout, weight: np.ndarray, bias: np.ndarray, stride: tuple[int, int],
              padding: tuple[int, int], max_keys: int = 0) -> LinearPlan:
    """Diagonals, output layout and BSGS split of a convolution on layout `inp` (`max_keys` as
    in `linear.prepare`)."""
    return prepare(conv_map(inp, weight, bias, stride, padding), max_keys)
