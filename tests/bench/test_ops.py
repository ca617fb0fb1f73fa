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


def _shipped_plans(ckks) -> dict[str, object]:
    """Every shipped Program, recompiled on the insecure ring as --smoke does."""
    plans = {}
    for folder in prog.shipped():
        program = prog.load(folder)
        program.ckks = None
        plans[str(folder)] = compile(program, ckks)
    return plans


def test_the_smoke_run_times_every_unit_the_shipped_programs_need(tmp_path, insecure_ckks):
    out = tmp_path / "ops.json"
    ring = json.dumps(dataclasses.asdict(insecure_ckks))
    done = subprocess.run([sys.executable, str(SCRIPT), "--smoke", ring, "--json", str(out)],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    got = json.loads(out.read_text())
    assert got["smoke"] and "provenance" in got
    plans = _shipped_plans(insecure_ckks)
    assert len(plans) >= 4  # the built-in, real-time and PyFlyt students
    needed = needed_units(list(plans.values()))
    assert len(got["units"]) == len(needed)
    for entry in got["units"]:
        (params,) = [p for p in needed if p.ring_dim == entry["params"]["ring_dim"]
                     and p.depth == entry["params"]["depth"]
                     and p.scaling_bits == entry["params"]["scaling_bits"]]
        have = {(e["operation"], e["level"]): e["seconds"] for e in entry["seconds"]}
        assert set(have) == needed[params] and all(s >= 0 for s in have.values())
        level = min(lv for op, lv in have if op == "rotate")
        assert have[("rotate", level)] > have[("add", level)]  # a key switch outweighs a sum
    assert sorted(s["program"] for s in got["in_situ"]) == sorted(plans)
    for situ in got["in_situ"]:
        assert situ["frames"] == 1
        run = {(e["operation"], e["level"]): e["count"] for e in situ["operations"]}
        # one frame's calls, as the model counts them
        assert run == dict(plan_costs(plans[situ["program"]]).total())
