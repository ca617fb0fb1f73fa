"""The FHE-aware student's shape chosen by the cost model: predicted seconds per decision of
candidate shapes, before any of them is trained.

    .venv/bin/python bench/student_shapes.py --programs runs/shapes \
        --json bench/results/student_shapes_ops.json
    .venv/bin/python bench/ops.py --json bench/results/ops_costs_shapes.json --in-situ 0 \
        $(for p in runs/shapes/*; do echo --program $p; done)
    .venv/bin/python bench/student_shapes.py --units bench/results/ops_costs_shapes.json \
        --json bench/results/student_shapes.json

(the first run saves each candidate's Program, so that bench/ops.py measures the unit costs of
every chain they use; without `--units` the rows have operations but no seconds).

Each candidate `F,k,s,h,fc2` is an `FHEStudent(filters=F, kernel=k, stride=s, hidden=h,
fc2=...)` with seeded random weights and BatchNorm statistics, its activations calibrated on
seeded random frames: the operations a Program does depend on its shapes and its chain, not
on its weights (dense weights have no zero diagonals to skip). Each is exported and compiled
at 128-bit as `ciphernav compile` does, and `pipeline.costs.cost_table` prices its operations
with the unit costs in `--units` (all from one bench/ops.py run, so that the candidates and
the shipped student, the first row, are priced alike). A candidate whose parameters the units
file does not cover gets no seconds and its row says which units to measure. The JSON has,
per candidate, its depth, ring, flattened size, predicted and lower-bound seconds in total and
per step, and the ratio to the shipped student's predicted seconds (which carries over to a
quieter machine better than the seconds do). Nothing is asserted.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ciphernav.config import CKKSConfig, ExportConfig
from ciphernav.export.networks import server_layers
from ciphernav.fhe import program as prog
from ciphernav.fhe.compile import compile as compile_program
from ciphernav.fhe.costs import counts_to_json
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.teacher import INPUT_SHAPE
from ciphernav.pipeline.costs import cost_table
from ciphernav.pipeline.export import export_program
from ciphernav.provenance import write_json

SHIPPED = "20,8,4,256,fc2"
CANDIDATES = (SHIPPED, "20,8,4,64,fc2", "16,4,4,64,fc2", "20,8,4,64,-", "16,8,4,64,-",
              "12,8,4,64,-", "16,6,4,64,-", "16,5,5,64,-", "16,4,4,64,-")


@dataclass(frozen=True)
class Shape:
    """One candidate: conv filters, kernel, stride, fc1 width, and whether it has fc2."""

    filters: int
    kernel: int
    stride: int
    hidden: int
    fc2: bool

    @classmethod
    def parse(cls, text: str) -> Shape:
        parts = text.split(",")
        if len(parts) != 5 or parts[4] not in ("fc2", "-"):
            raise argparse.ArgumentTypeError(f"{text!r}: give F,k,s,h,fc2 or F,k,s,h,-")
        f, k, s, h = (int(v) for v in parts[:4])
        return cls(f, k, s, h, parts[4] == "fc2")

    def network(self, seed: int) -> FHEStudent:
        """The candidate with seeded weights and BatchNorm statistics, in eval mode."""
        torch.manual_seed(seed)
        net = FHEStudent(self.filters, self.kernel, self.stride, self.hidden, fc2=self.fc2)
        with torch.no_grad():
            net.train()(torch.rand(64, *INPUT_SHAPE))
        return net.eval()


    def name(self) -> str:
        return f"{self.filters}-{self.kernel}-{self.stride}-{self.hidden}-" + (
            "fc2" if self.fc2 else "no_fc2")


def price(shape: Shape, units: Path | None, threads: int, seed: int,
          programs: Path | None = None) -> dict[str, Any]:
    """One candidate's row: its chain and its cost table's seconds (with `units`); its Program
    saved under `programs` when given."""
    net = shape.network(seed)
    calib = np.random.default_rng(seed).random((64, *INPUT_SHAPE)).astype(np.float32)
    program, _ = export_program(server_layers(net), INPUT_SHAPE, calib, ExportConfig())
    if programs is not None:
        prog.save(program, programs / shape.name())
    plan = compile_program(program, CKKSConfig())
    table = cost_table(plan, units or Path("/nonexistent/units.json"), threads)
    note = table.note if units is not None else "no --units: operations only"
    return {"shape": vars(shape), "flattened": net.n_flatten, "depth": net.depth(),
            "ring_dim": plan.params.ring_dim, "scaling_bits": plan.params.scaling_bits,
            "predicted_seconds": table.total("predicted"),
            "lower_bound_seconds": table.total("bound"), "note": note,
            "steps": {r.name: {"predicted_seconds": r.predicted,
                               "operations": counts_to_json(r.operations)}
                      for r in table.rows}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--units", type=Path, help="bench/ops.py's JSON (else no seconds)")
    ap.add_argument("--programs", type=Path, help="save each candidate's Program here")
    ap.add_argument("--json", type=Path, required=True, help="where the table goes")
    ap.add_argument("--threads", type=int, default=2, help="threads the units were measured at")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("candidates", nargs="*", type=Shape.parse,
                    default=[Shape.parse(c) for c in CANDIDATES],
                    help="F,k,s,h,fc2 or F,k,s,h,- (default: the table's candidates)")
    args = ap.parse_args()
    rows = []
    for shape in args.candidates:
        row = price(shape, args.units, args.threads, args.seed, args.programs)
        rows.append(row)
        print(f"{shape}: depth {row['depth']}, predicted {row['predicted_seconds']} s "
              f"{row['note']}", flush=True)
    base = price(Shape.parse(SHIPPED), args.units, args.threads, args.seed)["predicted_seconds"]
    for row in rows:
        p = row["predicted_seconds"]
        row["ratio_to_shipped"] = None if p is None or base is None else p / base
    path = write_json(args.json, {"units": str(args.units), "threads": args.threads,
                                  "shipped": SHIPPED, "candidates": rows})
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
