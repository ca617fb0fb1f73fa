"""The Program: the IR a server holds (data only, no evaluation here).

A Program is an input shape plus a list of ops, each with its plaintext data and the
calibrated range of its input:

- ``conv2d``: weight [Cout, Cin, kh, kw], bias [Cout], stride (sh, sw), padding (ph, pw);
  BatchNorm already folded in.
- ``dense``: weight [out, in], bias [out].
- ``poly``: y = p(u), u = input_scale * x, with p given by ``coeffs`` in the ``power`` basis
  (p(u) = sum c_k u^k) or the ``chebyshev`` basis on ``interval`` [a, b]
  (p(u) = sum c_k T_k((2u - a - b) / (b - a))); ``interval`` is where p is valid (in u),
  ``replaces`` names the activation it stands for and ``max_error`` is its error there.
- ``relu_compare``: y = x * (1 + S(x / scale)) / 2, S = P_k o ... o P_1 the composite sign
  approximation (``stages``: power-basis coefficient lists on [-1, 1]; e.g. Cheon et al. 2019's
  f/g polynomials, the paper's CompG). ``scale`` is the largest |x| seen on calibration data
  times a margin.
- ``flatten`` / ``reshape``: a change of logical shape (free: the layout is folded into the
  next layer's weights).
- ``output``: the end; the values the client decrypts.

Saved as ``program.json`` (ops, shapes, ranges, coefficients, ``ckks`` parameters filled by
compile) plus ``weights.npz``. Loading refuses another ``FORMAT_VERSION`` or a malformed file.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_VERSION = 1

OP_KINDS = ("conv2d", "dense", "poly", "relu_compare", "flatten", "reshape", "output")


class ProgramError(ValueError):
    """A Program that is malformed, inconsistent, or of another format version."""


@dataclass
class Op:
    """One op: its kind, a unique name, scalar attributes, arrays, and calibrated input range."""

    kind: str
    name: str
    attrs: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    input_range: tuple[float, float] | None = None


def conv2d(name: str, weight: np.ndarray, bias: np.ndarray, stride: int | tuple[int, int] = 1,
           padding: int | tuple[int, int] = 0,
           input_range: tuple[float, float] | None = None) -> Op:
    """A conv2d op (cross-correlation, as torch)."""
    s = (stride, stride) if isinstance(stride, int) else tuple(stride)
    p = (padding, padding) if isinstance(padding, int) else tuple(padding)
    return Op("conv2d", name, {"stride": list(s), "padding": list(p)},
              {"weight": np.asarray(weight, float), "bias": np.asarray(bias, float)},
              input_range)


def dense(name: str, weight: np.ndarray, bias: np.ndarray,
          input_range: tuple[float, float] | None = None) -> Op:
    """A dense op: y = W x + b, W of shape [out, in]."""
    return Op("dense", name, {}, {"weight": np.asarray(weight, float),
                                  "bias": np.asarray(bias, float)}, input_range)


def poly(name: str, coeffs: list[float], interval: tuple[float, float], basis: str = "power",
         input_scale: float = 1.0, replaces: str = "", max_error: float = float("nan"),
         input_range: tuple[float, float] | None = None) -> Op:
    """A polynomial activation y = p(input_scale * x) valid on `interval` (in u)."""
    return Op("poly", name, {"coeffs": [float(c) for c in coeffs], "basis": basis,
                             "interval": [float(interval[0]), float(interval[1])],
                             "input_scale": float(input_scale), "replaces": replaces,
                             "max_error": float(max_error)}, {}, input_range)


def relu_compare(name: str, scale: float, stages: list[list[float]],
                 input_range: tuple[float, float] | None = None) -> Op:
    """ReLU as x * (1 + S(x / scale)) / 2 with S the composite sign approximation."""
    return Op("relu_compare", name, {"scale": float(scale),
                                     "stages": [[float(c) for c in s] for s in stages]},
              {}, input_range)


def flatten(name: str) -> Op:
    """Flatten to a vector (channel-major, as torch)."""
    return Op("flatten", name)


def reshape(name: str, shape: tuple[int, ...]) -> Op:
    """Reshape to `shape` (same number of values)."""
    return Op("reshape", name, {"shape": [int(s) for s in shape]})


def output(name: str = "output") -> Op:
    """The end of the Program."""
    return Op("output", name)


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


def _need(op: Op, key: str, ndim: int) -> np.ndarray:
    if key not in op.arrays:
        raise ProgramError(f"op {op.name!r} ({op.kind}) lacks array {key!r}")
    a = op.arrays[key]
    if a.ndim != ndim or not np.all(np.isfinite(a)):
        raise ProgramError(f"op {op.name!r}: {key} must be a finite {ndim}-d array, "
                           f"got shape {a.shape}")
    return a


def _attr(op: Op, key: str) -> Any:
    if key not in op.attrs:
        raise ProgramError(f"op {op.name!r} ({op.kind}) lacks attribute {key!r}")
    return op.attrs[key]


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
    if not program.ops or program.ops[-1].kind != "output":
        raise ProgramError("a Program must end with an 'output' op")
    for i, op in enumerate(program.ops):
        if op.kind not in OP_KINDS:
            raise ProgramError(f"op {i} has unknown kind {op.kind!r} "
                               f"(known: {', '.join(OP_KINDS)})")
        if op.name in names:
            raise ProgramError(f"duplicate op name {op.name!r}")
        names.add(op.name)
        if op.kind == "output" and i != len(program.ops) - 1:
            raise ProgramError("'output' must be the last op")
        shape = _op_shape(op, shape)
        out.append(shape)
    return out


def _op_shape(op: Op, shape: tuple[int, ...]) -> tuple[int, ...]:
    if op.kind == "conv2d":
        w, b = _need(op, "weight", 4), _need(op, "bias", 1)
        if len(shape) != 3 or w.shape[1] != shape[0] or b.shape[0] != w.shape[0]:
            raise ProgramError(f"conv2d {op.name!r}: weight {w.shape} / bias {b.shape} do not "
                               f"fit input {shape}")
        (sh, sw), (ph, pw) = _attr(op, "stride"), _attr(op, "padding")
        if sh < 1 or sw < 1 or ph < 0 or pw < 0:
            raise ProgramError(f"conv2d {op.name!r}: bad stride/padding")
        ho = (shape[1] + 2 * ph - w.shape[2]) // sh + 1
        wo = (shape[2] + 2 * pw - w.shape[3]) // sw + 1
        if ho < 1 or wo < 1:
            raise ProgramError(f"conv2d {op.name!r}: kernel larger than input {shape}")
        return (w.shape[0], ho, wo)
    if op.kind == "dense":
        w, b = _need(op, "weight", 2), _need(op, "bias", 1)
        if len(shape) != 1 or w.shape[1] != shape[0] or b.shape[0] != w.shape[0]:
            raise ProgramError(f"dense {op.name!r}: weight {w.shape} / bias {b.shape} do not fit "
                               f"input {shape} (flatten first)")
        return (w.shape[0],)
    if op.kind == "poly":
        coeffs, (a, b) = _attr(op, "coeffs"), _attr(op, "interval")
        if _attr(op, "basis") not in ("power", "chebyshev") or not coeffs or not a < b:
            raise ProgramError(f"poly {op.name!r}: needs basis power|chebyshev, coefficients "
                               "and an interval a < b")
        if not np.all(np.isfinite(coeffs)) or _attr(op, "input_scale") == 0:
            raise ProgramError(f"poly {op.name!r}: non-finite coefficients or zero input scale")
        return shape
    if op.kind == "relu_compare":
        stages = _attr(op, "stages")
        if _attr(op, "scale") <= 0 or not stages or not all(len(s) >= 2 for s in stages):
            raise ProgramError(f"relu_compare {op.name!r}: needs scale > 0 and comparator stages")
        return shape
    if op.kind == "flatten":
        return (int(np.prod(shape)),)
    if op.kind == "reshape":
        new = tuple(int(s) for s in _attr(op, "shape"))
        if int(np.prod(new)) != int(np.prod(shape)):
            raise ProgramError(f"reshape {op.name!r}: {shape} -> {new} changes the size")
        return new
    return shape


def save(program: Program, folder: str | Path) -> Path:
    """Write `program.json` and `weights.npz` into `folder`."""
    program.validate()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {}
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
