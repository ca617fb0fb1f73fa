"""Unit costs of the CKKS operations at every ring, level and digit count the Programs use.

    nice -n 10 python bench/ops.py --json bench/results/ops_costs.json [--threads 2]
        [--program DIR ...]
    python bench/ops.py --smoke CKKS_JSON --json OUT     (tests: 2 repeats, 1 pass)

The Programs: every shipped one (src/ciphernav/assets/**/programs) and any `--program` folder
(`ciphernav compile --out DIR` writes one, with the export settings it was asked for), each
compiled at its own parameters (128-bit, HEStd_128_classic). For each parameter set, every
(operation, level) of their cost model (`ciphernav.fhe.costs`) is timed by
`ciphernav.bench.units` with `--threads` OpenMP threads. Writes the `units` that `ciphernav
costs` and `ciphernav fhe-eval` predict from, and (`--in-situ`) each operation's mean seconds
inside a few random frames of each Program beside its unit cost, with the load average before
and after (the machine is shared), stamped with commit, command and machine. `--smoke`
recompiles the Programs with the CKKS settings it is given as JSON (the tests pass their
insecure ring, the `insecure_ckks` fixture) and runs one frame in situ; its figures are for
tests only.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from ciphernav import openmp

# OpenMP reads these once, when openfhe loads it: set them before any ciphernav.fhe import
openmp.configure(sys.argv, default_threads="2")

from ciphernav.bench.units import (  # noqa: E402
    REPEATS,
    ROUNDS,
    in_situ,
    measure_units,
    needed_units,
)
from ciphernav.config import CKKSConfig  # noqa: E402
from ciphernav.fhe import program as prog  # noqa: E402
from ciphernav.fhe.compile import Plan, compile  # noqa: E402
from ciphernav.provenance import write_json  # noqa: E402


def plans(folders: list[Path], smoke: CKKSConfig | None) -> dict[str, Plan]:
    """Each Program compiled at its parameters (smoke: recompiled with those settings)."""
    programs = {str(f): prog.load(f) for f in folders}
    if smoke is not None:
        for p in programs.values():
            p.ckks = None
    return {name: compile(p, smoke or CKKSConfig()) for name, p in programs.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", type=Path, required=True, help="where the unit costs go")
    ap.add_argument("--threads", type=int, default=2, help="OpenMP threads (set before load)")
    ap.add_argument("--program", type=Path, action="append", default=[],
                    help="a Program folder (besides the shipped ones)")
    ap.add_argument("--repeats", type=int, default=REPEATS, help="timed calls per unit and pass")
    ap.add_argument("--rounds", type=int, default=ROUNDS, help="passes through all units (median)")
    ap.add_argument("--in-situ", type=int, default=3, metavar="FRAMES",
                    help="also time each operation inside FRAMES random frames of each "
                         "Program (0: skip)")
    ap.add_argument("--smoke", type=json.loads, metavar="CKKS_JSON",
                    help="recompile with these CKKSConfig fields, 2 repeats, 1 pass (tests "
                    "only)")
    args = ap.parse_args()
    smoke = None if args.smoke is None else CKKSConfig(**args.smoke)
    compiled = plans(prog.shipped() + args.program, smoke)
    repeats, rounds = (2, 1) if smoke else (args.repeats, args.rounds)
    frames = min(1, args.in_situ) if smoke else args.in_situ
    load_before = os.getloadavg()
    units, situ = [], []
    for params, needed in needed_units(compiled.values()).items():
        print(f"ring 2^{params.ring_dim.bit_length() - 1}, depth {params.depth}: "
              f"{len(needed)} units", file=sys.stderr, flush=True)
        measured = measure_units(params, needed, args.threads, repeats, rounds,
                                 lambda m: print(m, file=sys.stderr, flush=True))
        names = [n for n, p in compiled.items() if p.params == params]
        units.append({**measured.to_dict(), "programs": names})
        situ += [{"program": n, "frames": frames,
                  "operations": in_situ(compiled[n], frames, measured)}
                 for n in names if frames]
    path = write_json(args.json, {"smoke": smoke is not None, "repeats": repeats, "rounds": rounds,
                                  "omp_num_threads": os.environ["OMP_NUM_THREADS"],
                                  "load_before": list(load_before),
                                  "load_after": list(os.getloadavg()), "units": units,
                                  "in_situ": situ})
    print(f"wrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
