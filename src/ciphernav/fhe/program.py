"""The Program: the IR a server holds (data only, no evaluation here).

A Program is an input shape plus a list of ops (`fhe.ops.base.Op`), each with its plaintext
data and the calibrated range of its input. The kinds, each specified by its module in
`fhe.ops` (data, oracle, compile step, depth and rotations), are those of `fhe.ops.RULES`:

- ``conv2d``: weight [Cout, Cin, kh, kw], bias [Cout], stride, padding; BatchNorm folded in;
- ``dense``: weight [out, in], bias [out];
- ``poly``: a polynomial activation in the power or Chebyshev basis on its interval;
- ``relu_compare``: ReLU by a composite sign approximation (the paper's CompG);
- ``flatten`` / ``reshape``: a change of logical shape (free);
- ``output``: the end; the values the client decrypts.

Their builders are re-exported here (``program.conv2d(...)`` and so on).

Saved as ``program.json`` (ops, shapes, ranges, coefficients, ``ckks`` parameters filled by
compile) plus ``weights.npz``. Loading refuses another ``FORMAT_VERSION`` or a malformed file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.fhe.ops import RULES, rule_of
from ciphernav.fhe.ops.base import Op, ProgramError
from ciphernav.fhe.ops.conv2d import conv2d
from ciphernav.fhe.ops.dense import dense
from ciphernav.fhe.ops.output import output
from ciphernav.fhe.ops.poly import poly
from ciphernav.fhe.ops.relu_compare import relu_compare
from ciphernav.fhe.ops.reshape import flatten, reshape

__all__ = ["FORMAT_VERSION", "Op", "Program", "ProgramError", "conv2d", "dense", "flatten",
           "infer_shapes", "load", "output", "poly", "relu_compare", "reshape", "save"]

FORMAT_VERSION = 1


@dataclass
class Program:
    """Input shape, ops, and the CKKS parameters it needs (filled by `fhe.compile`)."""

    input_shape: tuple[int, ...]
    ops: list[Op]
    ckks: dict[str, Any] = field(default_factory=dict)
    format_version: int = FORMAT_VERSION

    def shapes(self) -> list[tuple[int, ...]]:
        """Output shape of every op (validates the Program on the way)."""
        return infer_shapes(self)

    def validate(self) -> None:
        """Raise ProgramError if the Program is inconsistent."""
        infer_shapes(self)


def _ends(op: Op) -> bool:
    rule = RULES.get(op.kind)
    return rule is not None and rule.ends_program


def infer_shapes(program: Program) -> list[tuple[int, ...]]:
    """Check every op against its input shape; return each op's output shape."""
    if program.format_version != FORMAT_VERSION:
        raise ProgramError(f"Program format version {program.format_version} is not supported "
                           f"(this ciphernav reads version {FORMAT_VERSION}); re-export it")
    shape = tuple(int(s) for s in program.input_shape)
    if not shape or any(s <= 0 for s in shape):
        raise ProgramError(f"bad input shape {program.input_shape}")
    names: set[str] = set()
    out: list[tuple[int, ...]] = []
    if not program.ops or not _ends(program.ops[-1]):
        raise ProgramError("a Program must end with an 'output' op")
    for i, op in enumerate(program.ops):
        if op.kind not in RULES:
            raise ProgramError(f"op {i} has unknown kind {op.kind!r} "
                               f"(known: {', '.join(RULES)})")
        if op.name in names:
            raise ProgramError(f"duplicate op name {op.name!r}")
        names.add(op.name)
        if _ends(op) and i != len(program.ops) - 1:
            raise ProgramError("'output' must be the last op")
        shape = rule_of(op).shape(op, shape)
        out.append(shape)
    return out


def save(program: Program, folder: str | Path) -> Path:
    """Write `program.json` and `weights.npz` into `folder`."""
    program.validate()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    # values typed Any: np.savez(**arrays) would else match them to its allow_pickle: bool
    arrays: dict[str, Any] = {}
    ops = []
    for op in program.ops:
        keys = {}
        for key, arr in op.arrays.items():
            keys[key] = f"{op.name}.{key}"
            arrays[keys[key]] = arr
        ops.append({"kind": op.kind, "name": op.name, "attrs": op.attrs, "arrays": keys,
                    "input_range": list(op.input_range) if op.input_range else None})
    doc = {"format_version": program.format_version, "input_shape": list(program.input_shape),
           "ops": ops, "ckks": program.ckks}
    (folder / "program.json").write_text(json.dumps(doc, indent=1) + "\n")
    np.savez(folder / "weights.npz", **arrays)
    return folder


def shipped() -> list[Path]:
    """Every Program folder shipped inside the package (assets/programs, and those of
    assets/realtime and assets/pyflyt)."""
    root = Path(str(resources.files("ciphernav") / "assets"))
    return sorted(p.parent for p in root.glob("**/programs/*/program.json"))


def load(folder: str | Path) -> Program:
    """Read a Program saved by `save`; refuse other versions and malformed files."""
    folder = Path(folder)
    try:
        doc = json.loads((folder / "program.json").read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ProgramError(f"cannot read {folder / 'program.json'}: {exc}") from exc
    if not isinstance(doc, dict) or "format_version" not in doc:
        raise ProgramError(f"{folder / 'program.json'} is not a ciphernav Program")
    if doc["format_version"] != FORMAT_VERSION:
        raise ProgramError(f"Program format version {doc['format_version']} is not supported "
                           f"(this ciphernav reads version {FORMAT_VERSION}); re-export it")
    try:
        with np.load(folder / "weights.npz", allow_pickle=False) as npz:
            weights = {k: npz[k] for k in npz.files}
        ops = []
        for raw in doc["ops"]:
            arrays = {key: weights[ref] for key, ref in raw.get("arrays", {}).items()}
            rng = raw.get("input_range")
            ops.append(Op(raw["kind"], raw["name"], dict(raw.get("attrs", {})), arrays,
                          (float(rng[0]), float(rng[1])) if rng else None))
        program = Program(tuple(doc["input_shape"]), ops, dict(doc.get("ckks", {})),
                          doc["format_version"])
    except (KeyError, TypeError, ValueError, OSError) as exc:
        raise ProgramError(f"malformed Program in {folder}: {exc!r}") from exc
    program.validate()
    return program
