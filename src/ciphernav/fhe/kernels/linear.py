"""Linear maps by generalised diagonals with baby-step giant-step (Halevi-Shoup 2014/2018).

y_o = sum_g rot( sum_{i,b} rot(diag_{o,i,g+b}, -g) * rot(x_i, b), g ), then fold steps
y <- y + rot(y, r), then + bias. Baby rotations rot(x_i, b) are hoisted (one digit
decomposition per input ciphertext, EvalFastRotation per b) and shared by all outputs; giant
rotations are paid once per (output, g). Depth: 1 (one plaintext product per diagonal).
Rotations: |baby| per input + |giant| per output + len(fold) per output.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass
from typing import Any

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.packing import BSGS, LinearMap, bsgs_split, signed


@dataclass
class LinearPlan:
    """A LinearMap with its BSGS split and pre-rotated diagonals."""

    map: LinearMap
    split: BSGS
    #: per output ct: {g: [(input ct, b, pre-rotated diagonal)]}
    terms: list[dict[int, list[tuple[int, int, np.ndarray]]]]

    def rotations(self) -> set[int]:
        """Rotation indices this layer needs keys for."""
        s = self.map.slots
        rots = {int(signed(b, s)) for b in self.split.baby}
        rots |= {int(signed(g, s)) for g in self.split.giant}
        rots |= {int(signed(r, s)) for r in self.map.fold}
        return {r for r in rots if r % s}

    def cost(self) -> dict[str, int]:
        """Counts: plaintext products, hoisted baby rotations, giant and fold rotations."""
        babies = {(i, b) for t in self.terms for lst in t.values() for i, b, _ in lst if b}
        giants = sum(1 for t in self.terms for g in t if g)
        return {"diagonals": self.map.num_diagonals, "baby_rotations": len(babies),
                "giant_rotations": giants, "fold_rotations": len(self.map.fold) * len(self.terms)}


def prepare(lmap: LinearMap) -> LinearPlan:
    """Choose the BSGS split and pre-rotate every diagonal by its giant step."""
    slots = lmap.slots
    out_cts = lmap.out.num_cts
    offsets = np.concatenate([d for d, _ in lmap.diags.values()]) if lmap.diags else np.zeros(1)
    split = bsgs_split(offsets, slots, out_cts)
    terms: list[dict[int, list[tuple[int, int, np.ndarray]]]] = [defaultdict(list)
                                                                  for _ in range(out_cts)]
    for (o, i), (ds, vals) in lmap.diags.items():
        for d, v in zip(ds, vals):
            b = int(np.mod(d, split.n1))
            g = int(d) - b
            terms[o][g].append((i, b, np.roll(v, g)))
    return LinearPlan(lmap, split, [dict(t) for t in terms])


def apply(ctx: Context, plan: LinearPlan, cts: list[Any], cache: bool = True) -> list[Any]:
    """Evaluate the layer on input ciphertexts `cts`; returns the output ciphertexts.

    With `cache`, each diagonal's encoded plaintext is kept in `ctx` for later frames.
    """
    if len(cts) != plan.map.in_cts:
        raise ValueError(f"layer expects {plan.map.in_cts} ciphertexts, got {len(cts)}")
    need: dict[int, set[int]] = defaultdict(set)
    for t in plan.terms:
        for lst in t.values():
            for i, b, _ in lst:
                need[i].add(b)
    baby = {i: ctx.hoisted_rotations(cts[i], sorted(bs)) for i, bs in need.items()}
    outs = []
    for o, t in enumerate(plan.terms):
        acc = None
        for g in sorted(t):
            inner = None
            for j, (i, b, v) in enumerate(t[g]):
                key = (id(plan), o, g, j) if cache else None
                prod = ctx.mult_plain_cached(baby[i][b], v, key)
                inner = prod if inner is None else ctx.add(inner, prod)
            inner = ctx.rotate(inner, g)
            acc = inner if acc is None else ctx.add(acc, inner)
        if acc is None:
            raise ValueError(f"output ciphertext {o} of the layer has no diagonals")
        for r in plan.map.fold:
            acc = ctx.add(acc, ctx.rotate(acc, r))
        bias = plan.map.bias[o]
        if bias is not None and np.any(bias):
            acc = ctx.add_plain(acc, bias)
        outs.append(acc)
    return outs
