"""Dense layers: y = W x + b by the hybrid diagonal method (Halevi-Shoup / GAZELLE).

For W of shape [n_out, n_in] on an input repeating with period P (or spread over several
ciphertexts), m = next_pow2(n_out), n = max(P, m): diag_k[s] = W[s mod m, col((s+k) mod n)]
for k < m, y' = sum_k diag_k * rot(x, k) by BSGS (about 2 sqrt(m) rotations, m plaintext
products), then log2(n / m) rotate-and-sum steps y <- y + rot(y, m 2^j). The output holds y
in slots 0..n_out-1, repeated with period m - exactly the input layout the next dense layer
wants, so flatten and every layout change are folded into the weights.
Depth 1. Rotations: ~2 sqrt(m) + log2(n / m).
"""

from __future__ import annotations

import numpy as np

from ciphernav.fhe.kernels.linear import LinearPlan, prepare
from ciphernav.fhe.packing import Layout, dense_map


def plan_dense(inp: Layout, weight: np.ndarray, bias: np.ndarray) -> LinearPlan:
    """Diagonals, output layout and BSGS split of a dense layer on layout `inp`."""
    return prepare(dense_map(inp, weight, bias))
