"""Plain outputs and compiled plans are those recorded before the ops moved into `fhe.ops`.

`data/ops_baseline.json` was written by this file's recorder on the tree of commit aaf5afc
(one `if op.kind == ...` chain per module, `compile.Step` with optional fields): the shipped
FHE-aware student's Program (as loaded from the package, its parameters fixed in
program.json), a small Program with every op kind (conv2d, relu_compare of two stages,
flatten, dense, power and Chebyshev polys, a quadratic, reshapes) and a chain deep enough to
be bootstrapped (conftest's `deep_chain`), both compiled on the insecure test ring. Floats
are compared as their exact hex form, arrays as SHA-256 of their bytes: bit-identical
outputs, weights, diagonals, layouts, levels and rotation keys. The on-disk format is
unchanged: the shipped program.json saves back to the same text. The plans are compiled with
Horner's giant chain (`lazy_key_bytes=0`), the only form of a linear layer there was then.
The student_fhe entries were re-recorded on 2026-12-24 by this file's functions, when the
shipped student was redistilled from the new teacher (same shape, same plan apart from its
weights and decode scales); until then the current code reproduced aaf5afc's record of the
previous Program bit for bit.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from ciphernav.config import CKKSConfig
from ciphernav.fhe import compile as C
from ciphernav.fhe import plain, polys
from ciphernav.fhe import program as P
from ciphernav.fhe.ops.activation import AffineStep
from ciphernav.fhe.ops.bootstrap import BootstrapStep
from ciphernav.fhe.ops.linear import LinearStep
from ciphernav.fhe.ops.poly import PolyStep, SquareStep
from ciphernav.fhe.ops.relu_compare import ReluStep

BASELINE = json.loads((Path(__file__).parent / "data" / "ops_baseline.json").read_text())
SHIPPED = resources.files("ciphernav") / "assets" / "programs" / "student_fhe"
HORNER = CKKSConfig(lazy_key_bytes=0)


def _sha(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a).tobytes()).hexdigest()


def _hex(values) -> list[str]:
    return [float(v).hex() for v in np.ravel(values)]


def _layout(lay) -> str:
    return _sha(np.concatenate([[lay.num_cts, lay.period, lay.slots], lay.ct.ravel(),
                                lay.slot.ravel()]).astype(np.int64))


def _linear(lp) -> dict:
    h = hashlib.sha256()
    for t in lp.terms:
        for g in sorted(t):
            for i, b, v in t[g]:
                h.update(np.asarray([g, i, b], np.int64).tobytes())
                h.update(np.ascontiguousarray(v).tobytes())
    for bias in lp.map.bias:
        if bias is not None:
            h.update(np.ascontiguousarray(bias).tobytes())
    return {"terms": h.hexdigest(), "fold": [int(r) for r in lp.map.fold],
            "out_layout": _layout(lp.map.out), "rotations": sorted(int(r) for r in lp.rotations())}


def _step(s) -> dict:
    row = {"kind": s.kind, "op": s.op, "depth": s.depth}
    if isinstance(s, LinearStep):
        row.update(_linear(s.linear))
    elif isinstance(s, PolyStep):
        row["coeffs"] = _hex(s.coeffs)
    elif isinstance(s, ReluStep):
        row["stages"] = [_hex(st) for st in s.stages]
    elif isinstance(s, AffineStep):
        row["affine"] = _hex([s.scale, s.shift])
    elif isinstance(s, SquareStep):
        row["affine"] = _hex([s.sign, s.const])
    elif isinstance(s, BootstrapStep):
        row["slots"] = s.boot_slots
    return row


def _plan(plan) -> dict:
    return {"params": plan.params.to_dict(), "input_level": plan.input_level,
            "input_layout": _layout(plan.input_layout),
            "rotations": [int(r) for r in plan.rotations], "depth": plan.depth,
            "summary": plan.summary(), "steps": [_step(s) for s in plan.steps],
            "decode": {str(k): [float(a).hex(), float(b).hex(), _layout(lay)]
                       for k, (a, b, lay) in sorted(plan.decode.items())}}


def _plain(program, frames) -> list[dict]:
    out = []
    for x in frames:
        r = plain.run(program, x, keep_layers=True, warn=False)
        out.append({"output": _hex(r.output), "layers": {k: _sha(v) for k, v in r.layers.items()},
                    "out_of_range": r.out_of_range, "inputs": r.inputs,
                    "exact": _hex(plain.run_exact(program, x))})
    return out


def _every_kind() -> P.Program:
    rng = np.random.default_rng(0)
    return P.Program((1, 6, 6), [
        P.conv2d("c", rng.normal(size=(2, 1, 3, 3)), np.zeros(2), 1, 1, input_range=(0, 1)),
        P.relu_compare("r", 3.0, [list(polys.cheon_f(2)), list(polys.cheon_f(3))]),
        P.flatten("f"),
        P.dense("d", rng.normal(size=(3, 72)), np.ones(3)),
        P.poly("t", [0, 1, 0, -0.3], (-2, 2), replaces="tanh", max_error=0.01),
        P.reshape("rs", (3, 1)), P.reshape("rs2", (3,)),
        P.poly("q", [0.1, -0.4, -0.3], (-5, 5), input_scale=0.5, replaces="square"),
        P.poly("cheb", [0.2, 0.5, 0.0, 0.1], (-3, 3), basis="chebyshev", replaces="tanh",
               max_error=0.02),
        P.dense("e", rng.normal(size=(2, 3)), np.zeros(2)),
        P.output(),
    ])


def _shipped() -> P.Program:
    with resources.as_file(SHIPPED) as folder:
        return P.load(folder)


@pytest.fixture(scope="module")
def recorded(insecure_ckks, deep_chain) -> dict:
    return {
        "student_fhe": {"plain": _plain(_shipped(),
                                        np.random.default_rng(0).random((3, 1, 50, 150))),
                        "plan": _plan(C.compile(_shipped(), HORNER))},
        "small": {"plain": _plain(_every_kind(),
                                  np.random.default_rng(1).normal(size=(2, 1, 6, 6))),
                  "plan": _plan(C.compile(_every_kind(), replace(insecure_ckks,
                                                                  lazy_key_bytes=0)))},
        "boot": {"plain": _plain(deep_chain(np.random.default_rng(9)),
                                 np.random.default_rng(2).random((2, 8))),
                 "plan": _plan(C.compile(deep_chain(np.random.default_rng(9)),
                                         replace(insecure_ckks, max_depth=20,
                                                 lazy_key_bytes=0)))},
    }


@pytest.mark.parametrize("program", ["student_fhe", "small", "boot"])
def test_plain_outputs_are_bit_identical_to_the_recorded_ones(recorded, program):
    assert recorded[program]["plain"] == BASELINE[program]["plain"]


@pytest.mark.parametrize("program", ["student_fhe", "small", "boot"])
def test_the_compiled_plan_is_the_recorded_one(recorded, program):
    got = json.loads(json.dumps(recorded[program]["plan"], sort_keys=True))
    assert got == BASELINE[program]["plan"]


def test_the_shipped_program_saves_back_to_the_same_json(tmp_path):
    P.save(_shipped(), tmp_path)
    with resources.as_file(SHIPPED) as folder:
        assert (tmp_path / "program.json").read_text() == (folder / "program.json").read_text()
