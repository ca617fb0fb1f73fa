"""bootstrap: a step `fhe.compile` places where the modulus chain runs out (no Program op).

A ciphertext whose values repeat with period P (the live values' period after a dense layer,
or all slots) is refreshed by OpenFHE's sparse-slot CKKS bootstrapping at P slots
(CoeffsToSlots, ApproxModEval, SlotsToCoeffs at level budget `compile.BOOT_LEVEL_BUDGET`);
its pending rescale is done first. A refreshed ciphertext comes back at level
`backend.bootstrap_depth(...)` - 1 (measured at level budget [1, 1]), which compile's segment
length already takes off; the step itself counts no depth.
Depth 0 (in the plan's count). Rotations: none of the plan's; bootstrapping keys per slot
count (`backend.Context.bootstrap_keygen`).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any, ClassVar

from ciphernav.fhe.backend import Context
from ciphernav.fhe.kernels.linear import LinearPlan
from ciphernav.fhe.ops.base import ProgramError, Step
from ciphernav.fhe.packing import Layout


@dataclass(frozen=True, eq=False, kw_only=True)
class BootstrapStep(Step):
    """Refresh every ciphertext at `boot_slots` slots (0 until laid out)."""

    kind: ClassVar[str] = "bootstrap"
    op: int | None = None
    depth: int = 0
    boot_slots: int = 0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.op is not None or self.depth != 0 or self.boot_slots < 0:
            raise ProgramError("a bootstrap step belongs to no op, counts no depth, and "
                               f"refreshes a non-negative slot count (got {self.boot_slots})")

    def lay_out(self, layout: Layout, plans: Iterator[LinearPlan]) -> tuple[Step, Layout]:
        """At the live values' period where one ciphertext holds them with room to spare."""
        one = layout.num_cts == 1 and layout.period < layout.slots
        return replace(self, boot_slots=layout.period if one else layout.slots), layout

    def apply(self, ctx: Context, cts: list[Any], cache: bool) -> list[Any]:
        return [ctx.bootstrap(ctx.rescale(c), self.boot_slots) for c in cts]

    def summary(self) -> dict[str, Any]:
        return {"slots": self.boot_slots}
