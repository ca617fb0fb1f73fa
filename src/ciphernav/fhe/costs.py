"""The cost model: each Program step's OpenFHE operations at their levels, and its seconds.

Counts. `plan_costs` walks a compiled plan on symbolic ciphertexts (`fhe.tally`): each step
states its operations (`ops.base.Step.costs`: the linear steps in closed form,
`kernels.linear.count`; the others by their own kernel on a `Tally`), as (operation, level)
with the operations of `tally.OPERATIONS`: key switches (rotate, hoisted_rotate, and hoist, the
digit decomposition hoisted rotations share), ciphertext products with relinearisation (mult,
square), plaintext and scalar products, additions, rescales and bootstraps. The run's last
rescale (`execute.run`, outside the steps' seconds) is `PlanCosts.finish`. tests/fhe/test_costs.py
checks these counts against a run that counts OpenFHE's calls (`backend.CountingCryptoContext`).

Seconds. `UnitCosts` are the seconds of one operation at each level for one parameter set
(ring, depth, scaling, first modulus, key-switching digits, security) and thread count, as
`bench/ops.py` measures them on this machine (bench/results/ops_costs.json); a step's predicted
seconds are the sum of its counts times those unit costs (`UnitCosts.seconds`).

Lower bound (`lower_bound`), under the current algorithms, of what no schedule avoids:
- a linear step still needs one plaintext product per nonzero generalised diagonal
  (Halevi-Shoup's diagonal method), one addition per diagonal beyond the first of each output,
  and for each output's set S of diagonal offsets a baby set B and a
  giant set G with B + G covering S, so |B| |G| >= |S| and at least ceil(2 sqrt |S|) - 2 nonzero
  rotations; rotations are priced as hoisted ones (the cheaper kind), once per layer for its
  largest output (baby steps are shared), the rescales as counted;
- activations (Chebyshev division at the optimal depth, Cheon et al.'s comparator stages) and
  bootstraps keep their counted operations: no schedule changes their products;
- the fold rotations and bias additions of a layout choice are left out.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass
from math import ceil, sqrt
from pathlib import Path
from typing import Any

from ciphernav.fhe import backend
from ciphernav.fhe.compile import Plan
from ciphernav.fhe.ops.linear import LinearStep
from ciphernav.fhe.tally import OPERATIONS, Counts, Sym, Tally


class CostError(ValueError):
    """Unit costs missing for the operations or parameters asked."""


@dataclass(frozen=True)
class StepCost:
    """One plan step's name, kind and OpenFHE operations (operation, level) -> count."""

    name: str
    kind: str
    counts: Counts

    def total(self, operation: str) -> int:
        """How many `operation`s at any level."""
        return sum(n for (op, _), n in self.counts.items() if op == operation)


@dataclass(frozen=True)
class PlanCosts:
    """Each step's operations, and the run's closing rescale (`finish`)."""

    steps: tuple[StepCost, ...]
    finish: Counts

    def total(self) -> Counts:
        """Every operation of the run, the closing rescale included."""
        out: Counts = Counter(self.finish)
        for s in self.steps:
            out.update(s.counts)
        return out


def _names(plan: Plan) -> list[str]:
    ops = plan.program.ops
    return [ops[s.op].name if s.op is not None else s.kind for s in plan.steps]


def plan_costs(plan: Plan) -> PlanCosts:
    """The OpenFHE operations of every step of `plan`, from its fresh inputs."""
    tally = Tally(plan.params)
    cts = [Sym(plan.input_level) for _ in range(plan.input_layout.num_cts)]
    steps = []
    for step, name in zip(plan.steps, _names(plan)):
        before = Counter(tally.counts)
        cts = step.costs(tally, cts)
        steps.append(StepCost(name, step.kind, tally.counts - before))
    before = Counter(tally.counts)
    for c in cts:
        tally.rescale(c)
    return PlanCosts(tuple(steps), tally.counts - before)


def params_key(params: backend.CKKSParams) -> dict[str, Any]:
    """What unit costs depend on: ring, chain, digits, security (bootstrap set-up apart)."""
    return {"ring_dim": params.ring_dim, "depth": params.depth,
            "scaling_bits": params.scaling_bits, "first_mod_bits": params.first_mod_bits,
            "num_large_digits": params.num_large_digits, "security": params.security_level}


@dataclass(frozen=True)
class UnitCosts:
    """Seconds of each operation at each level for one parameter set and thread count."""

    params: Mapping[str, Any]
    threads: int
    seconds_of: Mapping[tuple[str, int], float]

    def fits(self, params: backend.CKKSParams, threads: int) -> bool:
        """Whether these are the unit costs of `params` at `threads` threads."""
        return dict(self.params) == params_key(params) and self.threads == threads

    def missing(self, counts: Counts) -> list[tuple[str, int]]:
        """The (operation, level) pairs of `counts` without a unit cost."""
        return sorted(k for k, n in counts.items() if n and k not in self.seconds_of)

    def seconds(self, counts: Counts) -> float:
        """Predicted seconds of `counts` (CostError naming any unit not measured)."""
        gone = self.missing(counts)
        if gone:
            raise CostError(f"no unit cost for {gone} at {dict(self.params)}: run "
                            "`python bench/ops.py --json bench/results/ops_costs.json` for the "
                            "Program's parameters")
        return float(sum(n * self.seconds_of[k] for k, n in counts.items() if n))

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (one entry of ops_costs.json's "units")."""
        return {"params": dict(self.params), "threads": self.threads,
                "seconds": [{"operation": op, "level": lv, "seconds": s}
                            for (op, lv), s in sorted(self.seconds_of.items())]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> UnitCosts:
        """Inverse of `to_dict`."""
        return cls(dict(data["params"]), int(data["threads"]),
                   {(e["operation"], int(e["level"])): float(e["seconds"])
                    for e in data["seconds"]})


def load_unit_costs(path: str | Path, params: backend.CKKSParams, threads: int) -> UnitCosts:
    """The unit costs in `path` (bench/ops.py's JSON) for `params` at `threads` threads."""
    path = Path(path)
    if not path.exists():
        raise CostError(f"{path} does not exist: run `python bench/ops.py --json {path}`")
    entries = [UnitCosts.from_dict(e) for e in json.loads(path.read_text())["units"]]
    for e in entries:
        if e.fits(params, threads):
            return e
    have = [(dict(e.params), e.threads) for e in entries]
    raise CostError(f"{path} has no unit costs for {params_key(params)} at {threads} threads "
                    f"(it has "
                    f"{have}): run bench/ops.py with --program for this Program")


def _linear_floor(step: LinearStep, counted: Counts) -> Counts:
    """What the diagonal method cannot avoid for one linear step (module doc); `counted`: its
    counted operations (their level and rescales are kept)."""
    plan = step.linear
    if plan is None:
        raise CostError("the linear step has not been laid out (compile it first)")
    level = max((lv for (op, lv) in counted if op == "mult_plain"), default=0)
    slots = plan.map.slots
    diagonals = sum(len(lst) for t in plan.terms for lst in t.values())
    widest = max(len({(g + b) % slots for g, lst in t.items() for _, b, _ in lst})
                 for t in plan.terms)
    floor: Counts = Counter({("mult_plain", level): diagonals,
                             ("add", level): diagonals - len(plan.terms),
                             ("hoisted_rotate", level): max(0, ceil(2 * sqrt(widest)) - 2)})
    floor.update({k: n for k, n in counted.items() if k[0] == "rescale"})
    return floor


def lower_bound(plan: Plan, costs: PlanCosts) -> PlanCosts:
    """`costs` with each linear step's operations replaced by its floor (module doc)."""
    steps = []
    for step, cost in zip(plan.steps, costs.steps):
        if isinstance(step, LinearStep):
            steps.append(StepCost(cost.name, cost.kind, +_linear_floor(step, cost.counts)))
        else:
            steps.append(cost)
    return PlanCosts(tuple(steps), costs.finish)


def counts_to_json(counts: Counts) -> list[dict[str, Any]]:
    """[{"operation", "level", "count"}] in the order of `tally.OPERATIONS`, then level."""
    order = {op: i for i, op in enumerate(OPERATIONS)}
    return [{"operation": op, "level": lv, "count": n}
            for (op, lv), n in sorted(counts.items(), key=lambda kv: (order[kv[0][0]], kv[0][1]))
            if n]


@dataclass(frozen=True)
class Predicted:
    """Per step its counts, predicted seconds and lower-bound seconds; and the totals."""

    steps: tuple[tuple[StepCost, float, float], ...]
    seconds: float
    bound_seconds: float


def predict(plan: Plan, units: UnitCosts) -> Predicted:
    """Each step's predicted and lower-bound seconds from `units`."""
    costs = plan_costs(plan)
    bound = lower_bound(plan, costs)
    rows = tuple((c, units.seconds(c.counts), units.seconds(b.counts))
                 for c, b in zip(costs.steps, bound.steps))
    return Predicted(rows, sum(r[1] for r in rows), sum(r[2] for r in rows))


def totals_by_operation(counts: Counts) -> dict[str, int]:
    """How many of each operation, any level (for printing)."""
    out: dict[str, int] = {}
    for (op, _), n in counts.items():
        out[op] = out.get(op, 0) + n
    return {op: out[op] for op in OPERATIONS if out.get(op)}
