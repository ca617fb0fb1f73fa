"""Linear maps by generalised diagonals with baby-step giant-step (Halevi-Shoup 2014/2018).

y_o = sum_g rot( I_{o,g}, g ), I_{o,g} = sum_{i,b} rot(diag_{o,i,g+b}, -g) * rot(x_i, b), then
fold steps y <- y + rot(y, r), then + bias. Baby rotations rot(x_i, b) are hoisted (one digit
decomposition per input ciphertext, EvalFastRotation per b) and shared by all outputs; the
giant sum is evaluated in one of two forms:
- Horner order (`packing.giant_chain`: rotate by the gaps between consecutive giants, then by
  the first), which needs keys for the gaps, not for every giant;
- lazy (an output with at least `LAZY_GIANTS` nonzero giants, where the keys are not loaded
  one layer at a time): each I_{o,g} rotated by g with the rotation left in HYBRID key
  switching's extended basis P*Q, the giants summed there and brought back to Q by one
  ModDown per output instead of one per giant (Bossuat, Mouchet, Troncoso-Pastoriza and
  Hubaux, Eurocrypt 2021, section 4: the lazy ModDown of double hoisting). The baby steps
  keep their ModDown: their plaintext products need Q (the bindings encode no plaintext in
  P*Q). Keys: every giant instead of the gaps.
Depth: 1 (one plaintext product per diagonal). Rotations: |baby| per input + |giant| per
output + len(fold) per output; keys: baby steps, giant gaps (lazy: giants), first giants and
folds.
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.packing import BSGS, LinearMap, bsgs_split, chain_rotations, giant_chain, signed
from ciphernav.fhe.tally import Sym, Tally

_TOKENS = itertools.count()
#: nonzero giant steps per output from which the lazy form saves ModDowns (at two it saves one
#: ModDown and pays a lift to P*Q for the zero giant)
LAZY_GIANTS = 3


@dataclass
class LinearPlan:
    """A LinearMap with its BSGS split and pre-rotated diagonals."""

    map: LinearMap
    split: BSGS
    #: per output ct: {g: [(input ct, b, pre-rotated diagonal)]}
    terms: list[dict[int, list[tuple[int, int, np.ndarray]]]]
    #: giant sums in the extended basis, one ModDown per output (module doc), or Horner's
    lazy: bool = False
    #: names this layer's cached plaintexts in a Context (unique per process)
    token: int = field(default_factory=lambda: next(_TOKENS))

    def rotations(self) -> set[int]:
        """Rotation indices this layer needs keys for."""
        s = self.map.slots
        rots = {int(signed(b, s)) for b in self.split.baby}
        for t in self.terms:
            rots |= {int(signed(g, s)) for g in t} if self.lazy else chain_rotations(list(t), s)
        rots |= {int(signed(r, s)) for r in self.map.fold}
        return {r for r in rots if r % s}

    def cost(self) -> dict[str, int]:
        """Counts: plaintext products, hoisted baby rotations, giant and fold rotations."""
        babies = {(i, b) for t in self.terms for lst in t.values() for i, b, _ in lst if b}
        giants = sum(1 for t in self.terms for g in t if g)
        return {"diagonals": self.map.num_diagonals, "baby_rotations": len(babies),
                "giant_rotations": giants, "fold_rotations": len(self.map.fold) * len(self.terms)}


def prepare(lmap: LinearMap, max_keys: int = 0) -> LinearPlan:
    """Choose the BSGS split (at most `max_keys` baby and giant keys when > 0) and pre-rotate
    every diagonal by its giant step; the lazy giant form where `max_keys` is 0 and every
    output has `LAZY_GIANTS` nonzero giants (`fhe.compile` may still turn it off)."""
    slots = lmap.slots
    out_cts = lmap.out.num_cts
    offsets = np.concatenate([d for d, _ in lmap.diags.values()]) if lmap.diags else np.zeros(1)
    split = bsgs_split(offsets, slots, out_cts, max_keys=max_keys)
    terms: list[dict[int, list[tuple[int, int, np.ndarray]]]] = [defaultdict(list)
                                                                  for _ in range(out_cts)]
    for (o, i), (ds, vals) in lmap.diags.items():
        for d, v in zip(ds, vals):
            b = int(np.mod(d, split.n1))
            g = int(d) - b
            terms[o][g].append((i, b, np.roll(v, g)))
    lazy = max_keys == 0 and all(sum(1 for g in t if g % slots) >= LAZY_GIANTS for t in terms)
    return LinearPlan(lmap, split, [dict(t) for t in terms], lazy)


def apply(ctx: Context, plan: LinearPlan, cts: list[Any], cache: bool = True) -> list[Any]:
    """Evaluate the layer on input ciphertexts `cts`; returns the output ciphertexts.

    Inputs are rescaled once first (their pending FLEXIBLEAUTO rescale would otherwise be
    repeated in every product of every rotated copy). With `cache`, each diagonal's encoded
    plaintext is kept in `ctx` for later frames, at the level where it is consumed.
    """
    if len(cts) != plan.map.in_cts:
        raise ValueError(f"layer expects {plan.map.in_cts} ciphertexts, got {len(cts)}")
    cts = [ctx.rescale(c) for c in cts]
    need: dict[int, set[int]] = defaultdict(set)
    for t in plan.terms:
        for lst in t.values():
            for i, b, _ in lst:
                need[i].add(b)
    baby = {i: ctx.hoisted_rotations(cts[i], sorted(bs)) for i, bs in need.items()}
    slots = plan.map.slots
    outs = []
    for o, t in enumerate(plan.terms):
        if not t:
            raise ValueError(f"output ciphertext {o} of the layer has no diagonals")
        inner = partial(_group_sum, ctx, plan, baby, o, cache=cache)
        acc = _lazy_giants(ctx, t, inner) if plan.lazy else _horner_giants(ctx, t, inner, slots)
        for r in plan.map.fold:
            acc = ctx.add(acc, ctx.rotate(acc, r))
        bias = plan.map.bias[o]
        if bias is not None and np.any(bias):
            acc = ctx.add_plain_cached(acc, bias, ("bias", plan.token, o) if cache else None)
        outs.append(acc)
    return outs


def _group_sum(ctx: Context, plan: LinearPlan, baby: dict[int, dict[int, Any]], o: int, g: int,
               cache: bool) -> Any:
    """I_{o,g}: the products of output `o`'s giant group `g` with their baby rotations, summed."""
    acc = None
    for j, (i, b, v) in enumerate(plan.terms[o][g]):
        key = ("diag", plan.token, o, g, j) if cache else None
        prod = ctx.mult_plain_cached(baby[i][b], v, key)
        if acc is None:
            acc = prod
        else:
            ctx.add_inplace(acc, prod)
    return acc


def _horner_giants(ctx: Context, t: dict[int, Any], inner: Callable[[int], Any],
                   slots: int) -> Any:
    """sum_g rot(I_g, g) along `packing.giant_chain`: one rotation per gap, then by the first."""
    by_signed = {int(signed(g, slots)): g for g in t}
    if len(by_signed) != len(t):
        raise ValueError("an output ciphertext has two giant steps of one rotation")
    order, gaps, last = giant_chain(list(t), slots)
    acc = None
    for k in range(len(order) - 1, -1, -1):
        part = inner(by_signed[order[k]])
        if acc is None:
            acc = part
        else:
            acc = ctx.rotate(acc, gaps[k])
            ctx.add_inplace(acc, part)
    return ctx.rotate(acc, last) if last % slots else acc


def _lazy_giants(ctx: Context, t: dict[int, Any], inner: Callable[[int], Any]) -> Any:
    """sum_g rot(I_g, g) with every rotation left in P*Q and one ModDown (module doc)."""
    acc = None
    for g in sorted(t):
        part = ctx.extended_rotation(inner(g), g)
        if acc is None:
            acc = part
        else:
            ctx.add_inplace(acc, part)
    return ctx.mod_down(acc)


def count(tally: Tally, plan: LinearPlan, cts: list[Sym]) -> list[Sym]:
    """`apply`'s OpenFHE operations, in closed form, recorded in `tally` (`fhe.tally`).

    Each input: its pending rescale (`Context.rescale`); one hoist and one hoisted rotation per
    nonzero baby step it feeds. Each output, at the inputs' level L (after the rescale): one
    plaintext product per diagonal, one addition per diagonal beyond the first of each giant
    group, one rotation and one addition per giant group beyond the first (Horner), one rotation
    by the first giant when nonzero (lazy instead: one hoist and one extended rotation per
    nonzero giant, one lift to P*Q for a zero one, one ModDown), one rotation and addition per
    fold, one plaintext addition for a nonzero bias. Outputs at level L, scale degree 2. (A plan
    leaves every linear step a level, so its rescaled inputs are at scale degree 1.)
    """
    if len(cts) != plan.map.in_cts:
        raise ValueError(f"layer expects {plan.map.in_cts} ciphertexts, got {len(cts)}")
    cts = [tally.rescale(c) for c in cts]
    babies: dict[int, set[int]] = defaultdict(set)
    for t in plan.terms:
        for lst in t.values():
            for i, b, _ in lst:
                if b % plan.map.slots:
                    babies[i].add(b)
    for i, bs in babies.items():
        tally.hoisted_rotations(cts[i], sorted(bs))
    level = max(c.level for c in cts)
    outs = []
    for o, t in enumerate(plan.terms):
        products = sum(len(lst) for lst in t.values())
        tally.record("mult_plain", level, products)
        tally.record("add", level, products - 1 + len(plan.map.fold))
        tally.record("rotate", level, len(plan.map.fold))
        if plan.lazy:
            giants = sum(1 for g in t if g % plan.map.slots)
            tally.record("hoist", level, giants)
            tally.record("extended_rotate", level, giants)
            tally.record("extend", level, len(t) - giants)
            tally.record("mod_down", level)
        else:
            _, _, last = giant_chain(list(t), plan.map.slots)
            tally.record("rotate", level, len(t) - 1 + (1 if last % plan.map.slots else 0))
        bias = plan.map.bias[o]
        tally.record("add_plain", level, int(bias is not None and bool(np.any(bias))))
        outs.append(Sym(level, 2))
    return outs


def prepare_plaintexts(ctx: Context, plan: LinearPlan, level: int) -> int:
    """Encode (cache) every diagonal and bias of the layer for inputs arriving at `level`.

    `level` is the input's level after its rescale (`Context.rescale`): the Program's depth
    consumed before this layer. Returns the number of plaintexts encoded.
    """
    n = 0
    for o, t in enumerate(plan.terms):
        for g in sorted(t):
            for j, (_, _, v) in enumerate(t[g]):
                ctx.cached_plaintext(("diag", plan.token, o, g, j), v, level)
                n += 1
        bias = plan.map.bias[o]
        if bias is not None and np.any(bias):
            ctx.cached_plaintext(("bias", plan.token, o), bias, level, 2)
            n += 1
    return n
