"""bench/ops.py --smoke: unit costs for every (operation, level) the shipped Program uses."""

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

from ciphernav.bench.units import needed_units
from ciphernav.fhe import program as prog
from ciphernav.fhe.compile import compile
from ciphernav.fhe.costs import plan_costs

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "bench" / "ops.py"
SHIPPED = ROOT / "src/ciphernav/assets/programs/student_fhe"


def test_the_smoke_run_times_every_unit_the_shipped_program_needs(tmp_path, insecure_ckks):
    out = tmp_path / "ops.json"
    ring = json.dumps(dataclasses.asdict(insecure_ckks))
    done = subprocess.run([sys.executable, str(SCRIPT), "--smoke", ring, "--json", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    got = json.loads(out.read_text())
    assert got["smoke"] and "provenance" in got
    program = prog.load(SHIPPED)
    program.ckks = None  # as --smoke does: recompiled on the insecure ring
    plan = compile(program, insecure_ckks)
    (params, needed), = needed_units([plan]).items()
    (entry,) = got["units"]
    assert entry["params"]["ring_dim"] == params.ring_dim
    assert entry["params"]["depth"] == params.depth
    have = {(e["operation"], e["level"]): e["seconds"] for e in entry["seconds"]}
    assert set(have) == needed and all(s >= 0 for s in have.values())
    level = min(lv for op, lv in have if op == "rotate")
    assert have[("rotate", level)] > have[("add", level)]  # a key switch outweighs a sum
    (situ,) = got["in_situ"]
    assert situ["frames"] == 1
    run = {(e["operation"], e["level"]): e["count"] for e in situ["operations"]}
    assert run == dict(plan_costs(plan).total())  # one frame's calls, as the model counts them
