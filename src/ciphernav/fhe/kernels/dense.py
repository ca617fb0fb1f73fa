"""Dense layers: y = W x + b by the hybrid diagonal method (Halevi-Shoup / GAZELLE).

For W of shape [n_out, n_in] on an input repeating with period P (or spread over several
ciphertexts), m = next_pow2(n_out), n = max(P, m): diag_k[s] = W[s mod m, col((s+k) mod n)]
for k < m, y' = sum_k diag_k * rot(x, k) by BSGS (about 2 sqrt(m) rotations, m plaintext
products), then log2(n / m) rotate-and-sum steps y <- y + rot(y, m 2^j). The output holds y
in slots 0..n_out-1, repeated with period m - exactly the input layout the next dense layer
wants, so flatten and every layout change are folded into the weights.
Depth 1. Rotations: ~2 sqrt(m) + log2(n / m).

Two cheaper forms are chosen when the layouts allow and the cost model (key switches, a
plaintext product counting 1/10) says so: the block form (`packing.dense_block_map`: x
repeating with period p, n_out * p slots: one product and log2(p) rotations, output strided)
and the strided form (`packing.dense_strided_map`: x_i in slot q*i: n_out products, n_out - 1
hoisted rotations and log2(n_in) rotate-and-sum steps, output compact). A 64 -> 64 layer on a
period-64 input costs 6 rotations instead of 14 and 1 product instead of 64.
"""

from __future__ import annotations

import numpy as np

from ciphernav.fhe.kernels.linear import LinearPlan, prepare
from ciphernav.fhe.packing import Layout, dense_block_map, dense_map, dense_strided_map


def linear_cost(plan: LinearPlan) -> float:
    """The cost model: key switches, plus a tenth per plaintext product."""
    c = plan.cost()
    return (c["baby_rotations"] + c["giant_rotations"] + c["fold_rotations"]
            + 0.1 * c["diagonals"])


def dense_forms(inp: Layout, weight: np.ndarray, bias: np.ndarray,
                max_keys: int = 0) -> list[LinearPlan]:
    """Every form of the layer that fits layout `inp` (generic first); `max_keys` as in
    `linear.prepare`."""
    plans = [prepare(dense_map(inp, weight, bias), max_keys)]
    for build in (dense_block_map, dense_strided_map):
        lmap = build(inp, weight, bias)
        if lmap is not None:
            plans.append(prepare(lmap, max_keys))
    return plans


def plan_dense(inp: Layout, weight: np.ndarray, bias: np.ndarray) -> LinearPlan:
    """Diagonals, output layout and BSGS split of a dense layer on layout `inp` (cheapest form
    for this layer alone; `fhe.compile` chooses the forms of a chain of layers together)."""
    return min(dense_forms(inp, weight, bias), key=linear_cost)
