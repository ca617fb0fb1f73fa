"""Rebuild the README's cheap figures from this checkout and compare them with the committed JSON.

Run from a fresh clone after `make setup` (or `make test`):

    .venv/bin/python bench/reproduce.py --json bench/results/reproduce.json

Each check runs one `ciphernav` command, exactly as the README gives it, into a scratch folder,
and compares what it wrote with the committed figure it claims to reproduce:

- teacher: `evaluate --policy assets/teacher.zip --episodes 100` equals
  `bench/results/teacher.json` (evaluation is deterministic);
- teacher at 1 s: the same with `--latency 1` equals its point in `latency_sweep.json`;
- FHE-aware student: `evaluate --policy assets/student_fhe.pt --episodes 100` equals
  `assets/programs/student_fhe/evaluation.json`;
- intervals: `check-intervals --model assets/student_fhe.pt --worlds 40` equals
  `bench/results/intervals_fhe_student.json`;
- Program: `compile --model assets/student_fhe.pt` writes the shipped `program.json` and
  `weights.npz` (the calibrated input ranges may differ in float32 rounding);
- encrypted: `fhe-eval --model assets/student_fhe.pt --samples 20` has R2 vs the oracle
  >= 0.9999 and R2 vs torch no lower than `fhe_eval_fhe_student.json`'s, less 1e-6.

Timings are reported beside the committed ones (median seconds per decision) but do not fail
the run: they depend on what else shares the machine. The heavy networks (Student2, the
Teacher encrypted: minutes to hours, 16-17 GB) are not rebuilt here; their commands are in the
README. Exit status 1 if any check fails.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ciphernav.provenance import write_json

ROOT = Path(__file__).resolve().parents[1]
ASSETS = "src/ciphernav/assets"
RESULTS = ROOT / "bench" / "results"


@dataclasses.dataclass(frozen=True)
class Check:
    """One README figure: the command that rebuilds it and how to compare it."""

    name: str
    args: list[str]  # after `ciphernav`; OUT is replaced by the scratch output path
    compare: Callable[[Path], dict[str, Any]]  # scratch output -> {"ok", "committed", "measured"}
    folder: bool = False  # the command writes a folder at OUT, not a JSON file


def _load(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def _same(keys: tuple[str, ...], committed: dict[str, Any], measured: dict[str, Any]
          ) -> dict[str, Any]:
    want = {k: committed[k] for k in keys}
    got = {k: measured[k] for k in keys}
    return {"ok": want == got, "committed": want, "measured": got}


def _sweep_point(policy: str, latency: float) -> dict[str, Any]:
    points = _load(RESULTS / "latency_sweep.json")["points"]
    return next(p for p in points if p["policy"] == policy and p["latency_seconds"] == latency)


def _intervals(out: Path) -> dict[str, Any]:
    committed, measured = _load(RESULTS / "intervals_fhe_student.json"), _load(out)
    want = {"frames_outside": committed["frames_outside"],
            **{k: v["outside"] for k, v in committed["layers"].items()}}
    got = {"frames_outside": measured["frames_outside"],
           **{k: v["outside"] for k, v in measured["layers"].items()}}
    return {"ok": want == got, "committed": want, "measured": got}


def _program(out: Path) -> dict[str, Any]:
    """The same ops, attributes and weights; the calibrated input ranges (metadata the compiler
    reads for nothing but reports) may differ in float32 rounding between CPUs."""
    shipped = ROOT / ASSETS / "programs" / "student_fhe"
    committed, measured = _load(shipped / "program.json"), _load(out / "program.json")
    ranges = [(a.pop("input_range", None), b.pop("input_range", None))
              for a, b in zip(committed["ops"], measured["ops"])]
    drift = max((abs(x - y) / max(abs(x), 1e-12) for a, b in ranges if a and b
                 for x, y in zip(a, b)), default=0.0)
    weights = (shipped / "weights.npz").read_bytes() == (out / "weights.npz").read_bytes()
    same = committed == measured and weights and drift < 1e-5
    return {"ok": same,
            "committed": {"ops": len(committed["ops"])},
            "measured": {"ops": len(measured["ops"]), "same_weights": weights,
                         "input_range_relative_drift": drift}}


def _encrypted(out: Path) -> dict[str, Any]:
    committed, measured = _load(RESULTS / "fhe_eval_fhe_student.json"), _load(out)
    keys = ("r2_vs_plain", "r2_vs_torch")
    ok = (measured["r2_vs_plain"] >= 0.9999
          and measured["r2_vs_torch"] >= committed["r2_vs_torch"] - 1e-6)
    seconds = "seconds_per_inference"
    return {"ok": ok,
            "committed": {**{k: committed[k] for k in keys},
                          "median_seconds": committed[seconds]["median"]},
            "measured": {**{k: measured[k] for k in keys},
                         "median_seconds": measured[seconds]["median"]}}


def checks() -> list[Check]:
    teacher = _load(RESULTS / "teacher.json")["evaluation_seed0"]
    student = _load(ROOT / ASSETS / "programs" / "student_fhe" / "evaluation.json")
    keys = ("success_rate", "collision_rate", "mean_steps")
    return [
        Check("teacher", ["evaluate", "--policy", f"{ASSETS}/teacher.zip", "--episodes", "100",
                          "--json", "OUT"], lambda out: _same(keys, teacher, _load(out))),
        Check("teacher at 1 s", ["evaluate", "--policy", f"{ASSETS}/teacher.zip", "--episodes",
                                 "100", "--latency", "1", "--json", "OUT"],
              lambda out: _same(keys, _sweep_point("teacher.zip", 1.0), _load(out))),
        Check("FHE-aware student", ["evaluate", "--policy", f"{ASSETS}/student_fhe.pt",
                                    "--episodes", "100", "--json", "OUT"],
              lambda out: _same(keys, student, _load(out))),
        Check("intervals", ["check-intervals", "--model", f"{ASSETS}/student_fhe.pt",
                            "--worlds", "40", "--json", "OUT"], _intervals),
        Check("Program", ["compile", "--model", f"{ASSETS}/student_fhe.pt", "--out", "OUT"],
              _program, folder=True),
        Check("encrypted", ["fhe-eval", "--model", f"{ASSETS}/student_fhe.pt", "--samples", "20",
                            "--json", "OUT"], _encrypted),
    ]


def run(check: Check, scratch: Path) -> dict[str, Any]:
    """Run one check's command (the `ciphernav` next to this interpreter) and compare."""
    out = scratch / (check.name.replace(" ", "_") + ("" if check.folder else ".json"))
    args = [str(out) if a == "OUT" else a for a in check.args]
    entry = Path(sys.executable).with_name("ciphernav")
    start = time.perf_counter()
    proc = subprocess.run([str(entry), *args], cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    command = "ciphernav " + " ".join(check.args)
    if proc.returncode != 0:
        return {"name": check.name, "command": command, "ok": False, "seconds": round(wall, 1),
                "error": proc.stderr[-2000:]}
    result = check.compare(out)
    return {"name": check.name, "command": command, "seconds": round(wall, 1), **result}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, default=RESULTS / "reproduce.json")
    parser.add_argument("--only", action="append", help="run only the check(s) named")
    args = parser.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for check in checks():
            if args.only and check.name not in args.only:
                continue
            row = run(check, Path(scratch))
            print(f"{'ok  ' if row['ok'] else 'FAIL'} {row['name']}: "
                  f"committed {row.get('committed')} measured {row.get('measured')} "
                  f"({row['seconds']} s)", flush=True)
            rows.append(row)
    write_json(args.json, {"checks": rows, "all_ok": all(r["ok"] for r in rows)})
    return 0 if all(r["ok"] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
