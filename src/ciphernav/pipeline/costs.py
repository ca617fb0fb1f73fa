"""A plan's cost model as `ciphernav costs`, `compile` and `fhe-eval` show it.

Per step: its OpenFHE operations at their levels (`fhe.costs.plan_costs`) and its lower
bound's (`fhe.costs.lower_bound`, with or without unit costs), its predicted seconds and its
lower bound's (`fhe.costs.predict`) from unit costs for the plan's parameters at the thread
count of the run: those `bench/ops.py` measured (bench/results/ops_costs.json unless told
otherwise), or a `UnitCosts` timed in the same run (`fhe-eval --measure-units`); beside them,
where the plan was run, its measured seconds. Without unit costs for those parameters the
seconds are None and `note` says how to measure them.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ciphernav.fhe.compile import Plan
from ciphernav.fhe.costs import (
    CostError,
    UnitCosts,
    counts_to_json,
    load_unit_costs,
    lower_bound,
    params_key,
    plan_costs,
    predict,
    totals_by_operation,
)
from ciphernav.fhe.tally import Counts

DEFAULT_UNITS = Path("bench/results/ops_costs.json")
#: the table's `units` when they were timed in the same run as the plan
MEASURED_HERE = "measured in this run"


@dataclass(frozen=True)
class CostRow:
    """One step: name, kind, operations and its lower bound's, predicted / lower-bound /
    measured seconds."""

    name: str
    kind: str
    operations: Counts
    bound_operations: Counts
    predicted: float | None
    bound: float | None
    measured: float | None


@dataclass(frozen=True)
class CostTable:
    """Every step's row and the totals; `note` why seconds are missing (else empty)."""

    rows: tuple[CostRow, ...]
    units: str
    threads: int
    note: str

    def total(self, field: str) -> float | None:
        """Sum of a seconds column ("predicted", "bound", "measured"); None if any is."""
        values = [getattr(r, field) for r in self.rows]
        return None if any(v is None for v in values) else float(sum(values))

    def to_dict(self) -> dict[str, Any]:
        """The JSON form fhe-eval and costs write."""
        return {"units": self.units, "threads": self.threads, "note": self.note,
                "predicted_seconds": self.total("predicted"),
                "lower_bound_seconds": self.total("bound"),
                "measured_seconds": self.total("measured"),
                "steps": [{"name": r.name, "step": r.kind,
                           "operations": counts_to_json(r.operations),
                           "lower_bound_operations": counts_to_json(r.bound_operations),
                           "predicted_seconds": r.predicted, "lower_bound_seconds": r.bound,
                           "measured_seconds": r.measured} for r in self.rows]}


def cost_table(plan: Plan, units: Path | UnitCosts, threads: int,
               measured: Sequence[float] | None = None) -> CostTable:
    """The cost model of `plan` at `threads` threads, unit costs from `units` (a file of
    bench/ops.py's, or units timed in this run), beside the measured seconds per step where
    given (one per plan step)."""
    costs = plan_costs(plan)
    if measured is not None and len(measured) != len(costs.steps):
        raise ValueError(f"{len(measured)} measured steps for a plan of {len(costs.steps)}")
    seen: list[float | None] = (list(measured) if measured is not None
                                else [None] * len(costs.steps))
    floors = [b.counts for b in lower_bound(plan, costs).steps]
    try:
        got = predict(plan, _units_for(plan, units, threads))
    except CostError as exc:
        rows = tuple(CostRow(c.name, c.kind, c.counts, f, None, None, m)
                     for c, f, m in zip(costs.steps, floors, seen))
        return CostTable(rows, _source(units), threads, str(exc))
    rows = tuple(CostRow(c.name, c.kind, c.counts, f, s, b, m)
                 for (c, s, b), f, m in zip(got.steps, floors, seen))
    return CostTable(rows, _source(units), threads, "")


def _units_for(plan: Plan, units: Path | UnitCosts, threads: int) -> UnitCosts:
    if isinstance(units, UnitCosts):
        if not units.fits(plan.params, threads):
            raise CostError(f"the unit costs given are for {dict(units.params)} at "
                            f"{units.threads} threads, not this plan's "
                            f"{params_key(plan.params)} at {threads}")
        return units
    return load_unit_costs(units, plan.params, threads)


def _source(units: Path | UnitCosts) -> str:
    return MEASURED_HERE if isinstance(units, UnitCosts) else str(units)


def _seconds(v: float | None) -> str:
    return "-" if v is None else f"{v:.3f}"


def table_lines(table: CostTable) -> list[str]:
    """The table as text: one line per step (operations as count operation@level), then the
    totals and the whole run's operations."""
    lines = [f"{'step':<14} {'kind':<8} {'predicted s':>11} {'bound s':>9} {'measured s':>10}"
             "  operations (count operation@level)"]
    for r in table.rows:
        ops = ", ".join(f"{e['count']} {e['operation']}@{e['level']}"
                        for e in counts_to_json(r.operations))
        lines.append(f"{r.name:<14} {r.kind:<8} {_seconds(r.predicted):>11} "
                     f"{_seconds(r.bound):>9} {_seconds(r.measured):>10}  {ops or '-'}")
    lines.append(f"{'total':<23} {_seconds(table.total('predicted')):>11} "
                 f"{_seconds(table.total('bound')):>9} {_seconds(table.total('measured')):>10}")
    for label, field in (("operations per decision", "operations"),
                         ("lower bound's operations", "bound_operations")):
        every: Counts = sum((getattr(r, field) for r in table.rows), Counter())
        lines.append(f"{label}: " + ", ".join(
            f"{n} {op}" for op, n in totals_by_operation(every).items()))
    if table.note:
        lines.append(table.note)
    return lines
