"""What a Program op is, what each kind must define, and the encrypted steps ops compile to.

An `Op` is data: a kind, a unique name, scalar attributes, arrays, and the calibrated range of
its input; `program.json` stores exactly these. Every kind has one module in `fhe.ops` holding
its builder, its `OpRule` (shape rule, plaintext oracle, compile step) and the `Step`s it
compiles to, each calling one encrypted kernel; `fhe.ops.RULES` is the one table of kinds.

Compiling walks the ops with a `Fold`: the live ciphertext holds scale * x + shift for the
logical value x of the op just done. A linear op folds the next activation's input
normalisation (`OpRule.norm`, t = A x + B) into its weights and bias, so the ciphertext holds t;
an activation whose input arrives at another scale first gets an affine step. `Plan.decode`
keeps each op's Fold so the client can undo it.

Each step states its OpenFHE operations at their levels (`Step.costs`, the cost model of
`fhe.costs`).

A `Step` is frozen: compiling chooses every linear step's form after all steps are known and
returns new steps (`Step.lay_out`) rather than filling fields in.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.kernels.linear import LinearPlan
from ciphernav.fhe.packing import Layout
from ciphernav.fhe.tally import Sym, Tally


class ProgramError(ValueError):
    """A Program that is malformed, inconsistent, or of another format version."""


@dataclass
class Op:
    """One op: its kind, a unique name, scalar attributes, arrays, and calibrated input range."""

    kind: str
    name: str
    attrs: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    input_range: tuple[float, float] | None = None


def need_array(op: Op, key: str, ndim: int) -> np.ndarray:
    """`op.arrays[key]`, which must be a finite `ndim`-d array."""
    if key not in op.arrays:
        raise ProgramError(f"op {op.name!r} ({op.kind}) lacks array {key!r}")
    a = op.arrays[key]
    if a.ndim != ndim or not np.all(np.isfinite(a)):
        raise ProgramError(f"op {op.name!r}: {key} must be a finite {ndim}-d array, "
                           f"got shape {a.shape}")
    return a


def need_attr(op: Op, key: str) -> Any:
    """`op.attrs[key]`, which must be present."""
    if key not in op.attrs:
        raise ProgramError(f"op {op.name!r} ({op.kind}) lacks attribute {key!r}")
    return op.attrs[key]


@dataclass(frozen=True)
class Fold:
    """The live ciphertext holds scale * x + shift for the logical value x."""

    scale: float = 1.0
    shift: float = 0.0


@dataclass(frozen=True, eq=False, kw_only=True)
class Step(ABC):
    """One encrypted step of `depth` levels; `op` is the index of the Program op whose output
    it completes (None: a step between ops). `kind` names the class in reports."""

    kind: ClassVar[str]
    op: int | None
    depth: int

    def __post_init__(self) -> None:
        if self.depth < 0:
            raise ProgramError(f"a {self.kind} step cannot consume {self.depth} levels")

    @abstractmethod
    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        """Run the step's kernel on ciphertexts (`cache`: keep encoded plaintexts in ctx)."""

    def lay_out(self, layout: Layout, plans: Iterator[LinearPlan]) -> tuple[Step, Layout]:
        """The step as run on input `layout`, and its output layout (a linear step takes its
        chosen form from `plans`)."""
        return self, self.relayout(layout)

    def relayout(self, layout: Layout) -> Layout:
        """The output layout of a step that moves no value (the input's by default)."""
        return layout

    def rotations(self) -> set[int]:
        """Rotation keys the step needs."""
        return set()

    def prepare(self, ctx: Context, level: int) -> int:
        """Encode the step's plaintexts ahead for an input at `level`; how many."""
        return 0

    def summary(self) -> dict[str, Any]:
        """Costs for `Plan.summary`."""
        return {}

    def costs(self, tally: Tally, cts: list[Sym]) -> list[Sym]:
        """Record the step's OpenFHE operations in `tally` for input ciphertexts in states
        `cts`; the output states. By default the step's own kernel run on the symbolic
        ciphertexts (`fhe.tally`); a step whose counts have a closed form states it instead."""
        return self.apply(tally, cts, False)


class OpRule(ABC):
    """What one kind of op means: its shape rule, plaintext oracle and compile step."""

    kind: ClassVar[str]
    #: a change of logical shape only: compile looks through it for the next activation
    reshapes: ClassVar[bool] = False
    #: the op that ends every Program
    ends_program: ClassVar[bool] = False

    @abstractmethod
    def shape(self, op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
        """Check `op` against its input shape; its output shape (ProgramError if it does not
        fit)."""

    @abstractmethod
    def plain(self, op: Op, x: np.ndarray) -> tuple[np.ndarray, int | None]:
        """The op on one sample in numpy, as the encrypted run computes it; for an activation
        also the count of inputs outside its interval (None: not an activation)."""

    def exact(self, op: Op, x: np.ndarray) -> np.ndarray:
        """The function the op stands for (an activation's exact form)."""
        return self.plain(op, x)[0]

    def approximates(self, op: Op) -> bool:
        """Whether the op stands in for another function only inside its interval."""
        return False

    def norm(self, op: Op) -> tuple[float, float] | None:
        """(A, B): an activation wants its input as t = A x + B (None: not an activation)."""
        return None

    @abstractmethod
    def compile(self, op: Op, index: int, out_shape: tuple[int, ...], fold: Fold,
                nxt: tuple[float, float] | None) -> tuple[list[Step], Fold]:
        """The steps of op `index` on an input held as `fold`, and the Fold of its output;
        `nxt` is the next activation's `norm` when only reshapes lie between."""
