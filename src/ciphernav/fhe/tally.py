"""Symbolic ciphertexts and a Context that counts OpenFHE operations instead of doing them.

A `Sym` stands for a ciphertext by its state: OpenFHE's level (levels consumed) and scale
degree (2: a rescale pending under FLEXIBLEAUTO). A `Tally` is a `backend.Context` whose
arithmetic takes and returns `Sym`s and records each operation as (operation, level) with the
level the operation computes at, following OpenFHE's FLEXIBLEAUTO rules (probed on OpenFHE
1.x, checked against counted OpenFHE calls, `backend.CountingCryptoContext`, in
tests/fhe/test_costs.py):

- a product (ciphertext, plaintext or scalar factor; a square) computes at the largest operand
  level after rescaling each operand of degree 2 (level + 1), result degree 2;
- a sum (ciphertext, plaintext or scalar) gives the operand of the larger (level, degree);
- every ciphertext operand below the level an operation computes at is rescaled first (one
  "rescale" at its level; OpenFHE's level alignment is a rescale too);
- rotations keep level and degree; hoisting ("hoist") is one digit decomposition, each hoisted
  rotation ("hoisted_rotate") one key switch on it; an extended rotation is a hoist and one
  key switch left in the basis P*Q ("extended_rotate", no ModDown), "extend" lifts a
  ciphertext to that basis and "mod_down" brings a sum of such back (`backend.Context.mod_down`);
- `rescale` is `backend.Context.rescale`: an addition of a zero plaintext one level down, so a
  rescale and an "add_plain";
- a bootstrap counts once at its input level and returns a refreshed ciphertext at level
  `bootstrap_depth - 1` (compile's assumption; not checked on the insecure ring).

The operations: rotate, hoist, hoisted_rotate, extended_rotate (key switches), extend,
mod_down, mult and square (ciphertext products with relinearisation), mult_plain, mult_scalar,
add, add_plain, add_scalar, negate, rescale, bootstrap (`OPERATIONS`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ciphernav.fhe import backend

OPERATIONS = ("rotate", "hoist", "hoisted_rotate", "extended_rotate", "extend", "mod_down",
              "mult", "square", "mult_plain", "mult_scalar", "add", "add_plain", "add_scalar",
              "negate", "rescale", "bootstrap")

#: (operation, level) -> how many
Counts = Counter[tuple[str, int]]


@dataclass
class Sym:
    """A ciphertext's state: level (consumed) and scale degree (mutable: in-place additions)."""

    level: int
    deg: int = 1


class Tally(backend.Context):
    """A Context on symbolic ciphertexts that records operations in `counts` (no OpenFHE): the
    arithmetic the plan's kernels use (`kernels.linear`, `kernels.activations`, `fhe.ops`)."""

    def __init__(self, params: backend.CKKSParams) -> None:
        # no crypto context behind it, so no backend.Context.__init__: only the parameters
        self.params = params
        self.slots = params.slots
        self.counts: Counts = Counter()
        self.refresh_level = (backend.bootstrap_depth(params.bootstrap.level_budget) - 1
                              if params.bootstrap is not None else 0)

    def record(self, operation: str, level: int, n: int = 1) -> None:
        """Count `n` of `operation` at `level`."""
        if n:
            self.counts[(operation, level)] += n

    def _op(self, operation: str, operands: Sequence[Sym], level: int, deg: int) -> Sym:
        for o in operands:
            if o.level < level:
                self.record("rescale", o.level)
        self.record(operation, level)
        return Sym(level, deg)

    def _product(self, operation: str, *operands: Sym) -> Sym:
        return self._op(operation, operands, max(o.level + (o.deg == 2) for o in operands), 2)

    def _sum(self, operation: str, *operands: Sym) -> Sym:
        level, deg = max((o.level, o.deg) for o in operands)
        return self._op(operation, operands, level, deg)

    # -- the arithmetic the kernels use (backend.Context's, on Sym) ---------------------------
    def add(self, a: Any, b: Any) -> Any:
        return self._sum("add", a, b)

    def add_inplace(self, a: Any, b: Any) -> None:
        r = self._sum("add", a, b)
        a.level, a.deg = r.level, r.deg

    def negate(self, a: Any) -> Any:
        return self._sum("negate", a)

    def add_scalar(self, a: Any, c: float) -> Any:
        return self._sum("add_scalar", a)

    def add_plain_cached(self, a: Any, values: np.ndarray, key: Any) -> Any:
        return self._sum("add_plain", a)

    def mult(self, a: Any, b: Any) -> Any:
        return self._product("mult", a, b)

    def square(self, a: Any) -> Any:
        return self._product("square", a)

    def mult_scalar(self, a: Any, c: float) -> Any:
        return self._product("mult_scalar", a)

    def mult_plain_cached(self, a: Any, values: np.ndarray, key: Any) -> Any:
        return self._product("mult_plain", a)

    def rescale(self, a: Any) -> Any:
        if a.deg < 2 or a.level + 1 >= self.params.depth:
            return a
        return self._op("add_plain", [a], a.level + 1, 1)

    def rotate(self, a: Any, k: int) -> Any:
        if int(k) % self.slots == 0:
            return a
        return self._op("rotate", [a], a.level, a.deg)

    def hoisted_rotations(self, a: Any, ks: Sequence[int]) -> dict[int, Any]:
        nonzero = [k for k in ks if int(k) % self.slots]
        if nonzero:
            self.record("hoist", a.level)
        self.record("hoisted_rotate", a.level, len(nonzero))
        return {k: Sym(a.level, a.deg) if int(k) % self.slots else a for k in ks}

    def extended_rotation(self, a: Any, k: int) -> Any:
        if int(k) % self.slots == 0:
            self.record("extend", a.level)
        else:
            self.record("hoist", a.level)
            self.record("extended_rotate", a.level)
        return Sym(a.level, a.deg)

    def mod_down(self, a: Any) -> Any:
        self.record("mod_down", a.level)
        return Sym(a.level, a.deg)

    def bootstrap(self, a: Any, slots: int) -> Any:
        self.record("bootstrap", a.level)
        return Sym(self.refresh_level, 1)
