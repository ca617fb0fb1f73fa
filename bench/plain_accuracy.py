"""How far a network's Program is from its torch layers, without CKKS: the approximation gap.

    .venv/bin/python bench/plain_accuracy.py --model src/ciphernav/assets/student2.pt \
        --relu-mae 0.015 --relu-mae 0.008 --samples 200 \
        --json bench/results/plain_accuracy_student2.json

`fhe.plain` runs a Program with the same polynomials the encrypted run evaluates, and
`fhe-eval` checks every encrypted run against it (R2 1.00000 for every shipped network): so an
encrypted network's error against torch is the Program's, and this measures it over many
more frames than an encrypted run can afford. For each `--relu-mae` (the export's target mean
ReLU error of a comparator, `ExportConfig.relu_target_mae`) and each `--equalize` (per-channel
ReLU ranges, `ExportConfig.relu_equalize`) the model is exported as
`ciphernav compile` does and compiled at 128-bit (its depth and ring are in the row), and the
plaintext Program runs on `--samples` held-out frames (evaluation seed `--seed`, spread as
fhe-eval spreads them). Each row gives R2 and MAE against torch over all of them, and R2 over
the frames `fhe-eval --samples 3` and `--samples 20` take, so that an encrypted figure over
few frames can be read against the many. Nothing is asserted; one core, no keys.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.config import CKKSConfig, ExportConfig
from ciphernav.export.to_program import calibrate
from ciphernav.fhe import plain
from ciphernav.fhe.compile import compile as compile_program
from ciphernav.metrics import mae, r2
from ciphernav.pipeline.export import export_model, plan_line
from ciphernav.pipeline.frames import HeldOut, held_out_frames
from ciphernav.provenance import write_json

FHE_EVAL_SAMPLES = (3, 20)


def gap(model: Path, relu_mae: float, equalize: bool, samples: int, seed: int,
        max_ring: int) -> dict[str, Any]:
    """One export of `model` at `relu_mae`: its plaintext Program against torch."""
    exported = export_model(model, ExportConfig(relu_target_mae=relu_mae,
                                                relu_equalize=equalize))
    plan = compile_program(exported.program, CKKSConfig(max_ring_dim=max_ring))
    row: dict[str, Any] = {"relu_target_mae": relu_mae, "relu_equalize": equalize,
                           "depth": plan.params.depth, "ring_dim": plan.params.ring_dim,
                           "plan": plan_line(plan),
                           "comparator_depths": [r["depth"] for r in exported.report.layers
                                                 if r["replaces"] == "relu"]}
    for n in (samples, *FHE_EVAL_SAMPLES):
        frames = held_out_frames(model, n, HeldOut(seed))
        ref = calibrate(exported.layers, frames)[-1].reshape(n, -1)
        with np.errstate(all="ignore"):
            out = np.stack([plain.run(exported.program, f, warn=False).output.reshape(-1)
                            for f in frames])
        key = "all" if n == samples else f"fhe_eval_{n}"
        row[key] = {"frames": n, "r2_vs_torch": r2(ref, out), "mae_vs_torch": mae(ref, out)}
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, required=True)
    ap.add_argument("--relu-mae", type=float, action="append", required=True)
    ap.add_argument("--equalize", choices=("on", "off"), action="append",
                    help="ReLU channel equalisation (ExportConfig.relu_equalize); repeat for "
                    "both (default: off, the export's default)")
    ap.add_argument("--max-ring", type=int, default=65536,
                    help="largest ring the compile may choose (the Teacher needs 131072)")
    ap.add_argument("--samples", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed of the frames")
    ap.add_argument("--json", type=Path, required=True)
    args = ap.parse_args()
    rows = []
    settings = [(m, e == "on") for m in args.relu_mae for e in args.equalize or ["off"]]
    for relu_mae, equalize in settings:
        rows.append(gap(args.model, relu_mae, equalize, args.samples, args.seed, args.max_ring))
        a = rows[-1]["all"]
        print(f"relu-mae {relu_mae:g}, equalise {'on' if equalize else 'off'} "
              f"(comparators {rows[-1]['comparator_depths']} levels; {rows[-1]['plan']}): "
              f"R2 {a['r2_vs_torch']:.5f}, "
              f"MAE {a['mae_vs_torch']:.4f} over {a['frames']} frames; over fhe-eval's 3 / 20: "
              f"{rows[-1]['fhe_eval_3']['r2_vs_torch']:.5f} / "
              f"{rows[-1]['fhe_eval_20']['r2_vs_torch']:.5f}", flush=True)
    write_json(args.json, {"model": str(args.model), "seed": args.seed, "rows": rows})


if __name__ == "__main__":
    main()
