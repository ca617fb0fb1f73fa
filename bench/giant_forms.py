"""Lazy giant sums and fewer key-switching digits against the form a Program shipped with,
interleaved in one process.

    .venv/bin/python bench/giant_forms.py --rounds 12 \
        --program src/ciphernav/assets/realtime/programs/student_fhe_plan20 \
        --model src/ciphernav/assets/realtime/student_fhe_plan20.pt \
        --json bench/results/giant_forms_fast_plan20.json

Three compilations of one Program (`fhe.compile`), each with its own context and keys, the
layers' plaintexts encoded ahead as the server does (`execute.prepare`):

- `horner`: the parameters stored in the Program, giant steps in Horner order
  (`CKKSConfig(lazy_key_bytes=0)`): what ran before the lazy form existed;
- `lazy`: the stored parameters, giant steps summed in the extended basis with one ModDown
  per output (`fhe.kernels.linear`);
- `digits2`: the stored ring and depth with 2 key-switching digits (OpenFHE's default is 3
  above depth 3) at the largest scaling that keeps the ring (`fewer_digits`), lazy giant sums:
  smaller keys, but fewer scaling bits and, at 2^14, one more auxiliary prime.

Each round runs one decision of each variant in turn on the same frame (their order rotating),
so that the three see the same machine; `--threads` OpenMP threads. The frames are `--model`'s
held-out frames (`pipeline.frames.held_out_frames`, evaluation seed `--seed`), as fhe-eval's.
Written: each variant's parameters, rotation keys and key bytes, median seconds, the per-round
ratio to `horner` (median), and the largest difference from the plaintext oracle (`fhe.plain`)
and R2 against it (`metrics.r2`) over all rounds. Nothing is asserted.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from ciphernav import openmp

# OpenMP reads these once, when openfhe loads it: set them before any ciphernav.fhe import
openmp.configure(sys.argv, default_threads="2")

import numpy as np  # noqa: E402

from ciphernav.config import CKKSConfig  # noqa: E402
from ciphernav.fhe import backend, execute, plain  # noqa: E402
from ciphernav.fhe import program as P  # noqa: E402
from ciphernav.fhe.compile import Plan, compile  # noqa: E402
from ciphernav.metrics import r2  # noqa: E402
from ciphernav.pipeline.frames import HeldOut, held_out_frames  # noqa: E402
from ciphernav.provenance import write_json  # noqa: E402

VARIANTS = ("horner", "lazy", "digits2")


@dataclass
class Variant:
    """One compilation with its context, keys and timings."""

    name: str
    plan: Plan
    ctx: backend.Context
    keys: backend.Keys
    seconds: list[float]
    outputs: list[np.ndarray]

    def decide(self, x: np.ndarray) -> None:
        cts = execute.encrypt_input(self.ctx, self.plan, self.keys.public, x)
        t0 = time.perf_counter()
        out = execute.run(self.ctx, self.plan, cts).outputs
        self.seconds.append(time.perf_counter() - t0)
        self.outputs.append(execute.decrypt_output(self.ctx, self.plan, self.keys.secret, out))

    def summary(self, oracle: np.ndarray, base: list[float]) -> dict[str, Any]:
        got = np.stack([o.reshape(-1) for o in self.outputs])
        p = self.plan.params
        return {"params": p.to_dict(),
                "key_switching_digits": backend.key_switching_digits(p.depth,
                                                                     p.num_large_digits),
                "rotation_keys": len(self.plan.rotations),
                "key_bytes": (len(self.plan.rotations) + 1) * backend.key_switching_key_bytes(p),
                "median_seconds": statistics.median(self.seconds),
                "ratio_to_horner": statistics.median(s / b for s, b in zip(self.seconds, base)),
                "max_abs_vs_oracle": float(np.max(np.abs(got - oracle))),
                "r2_vs_oracle": r2(oracle, got), "seconds": self.seconds}


def fewer_digits(p: backend.CKKSParams, digits: int = 2) -> backend.CKKSParams:
    """`p`'s ring and depth with `digits` key-switching digits at the largest scaling (first
    modulus `CKKSConfig.headroom_bits` above it, as `compile` chooses) that keeps the ring."""
    headroom = CKKSConfig().headroom_bits
    for s in range(p.scaling_bits, 19, -1):
        q = backend.CKKSParams(p.ring_dim, p.depth, s, min(60, s + headroom), p.security_level,
                               digits)
        if backend.smallest_ring(replace(q, ring_dim=0)) == p.ring_dim:
            return q
    raise SystemExit(f"no scaling keeps ring {p.ring_dim} with {digits} digits")


def build(folder: Path, name: str) -> Variant:
    program = P.load(folder)
    if name == "digits2":  # a shipped Program stores its parameters
        program.ckks = fewer_digits(backend.CKKSParams.from_dict(program.ckks)).to_dict()
    plan = compile(program, CKKSConfig(lazy_key_bytes=0) if name == "horner" else None)
    ctx = execute.make_context(plan)
    keys = execute.make_keys(ctx, plan)
    execute.prepare(ctx, plan)
    return Variant(name, plan, ctx, keys, [], [])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--program", type=Path, required=True, help="a Program folder")
    ap.add_argument("--rounds", type=int, default=10)
    ap.add_argument("--threads", type=int, default=2, help="OpenMP threads (set before load)")
    ap.add_argument("--model", type=Path, required=True,
                    help="the model file the Program was exported from (its held-out frames)")
    ap.add_argument("--seed", type=int, default=0, help="evaluation seed of the frames")
    ap.add_argument("--json", type=Path, required=True)
    a = ap.parse_args()
    variants = [build(a.program, n) for n in VARIANTS]
    frames = held_out_frames(a.model, a.rounds, HeldOut(a.seed))
    for k, x in enumerate(frames):
        for v in variants[k % 3:] + variants[:k % 3]:
            v.decide(x)
        print(f"round {k + 1}/{a.rounds}: " + ", ".join(
            f"{v.name} {v.seconds[-1]:.3f} s" for v in variants), flush=True)
    oracle = np.stack([plain.run(variants[0].plan.program, x, warn=False).output.reshape(-1)
                       for x in frames])
    base = variants[0].seconds
    result = {"program": str(a.program), "rounds": a.rounds, "threads": a.threads,
              "variants": {v.name: v.summary(oracle, base) for v in variants}}
    write_json(a.json, result)
    for v in variants:
        s = result["variants"][v.name]
        print(f"{v.name}: median {s['median_seconds']:.3f} s, x{s['ratio_to_horner']:.3f} of "
              f"horner, {s['rotation_keys']} keys ({s['key_bytes'] / 2**20:.0f} MB), "
              f"R2 vs oracle {s['r2_vs_oracle']:.10f}")
    print(f"written {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
