"""The oracle: evaluate a Program in numpy with the same polynomials the encrypted run uses.

Every encrypted layer is checked against this. Activation inputs outside their polynomial's
interval (poly: u = input_scale * x outside [a, b]; relu_compare: |x / scale| > 1) are counted
per op. Where the op approximates another function (a comparator for ReLU, a fit of tanh),
they are reported with a RuntimeWarning, since there the approximation (and the encrypted
run) is no longer trustworthy; a trained polynomial activation (max_error 0) is the function
itself, so its interval is only the range it was trained on. `interval_report` gives those
rates over many frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ciphernav.fhe import polys
from ciphernav.fhe.program import Op, Program


@dataclass
class PlainResult:
    """Output, every op's output (when asked), and per activation op the count of inputs
    outside its interval (`out_of_range`) out of all its inputs (`inputs`)."""

    output: np.ndarray
    layers: dict[str, np.ndarray] = field(default_factory=dict)
    out_of_range: dict[str, int] = field(default_factory=dict)
    inputs: dict[str, int] = field(default_factory=dict)


def conv2d(x: np.ndarray, weight: np.ndarray, bias: np.ndarray, stride: tuple[int, int],
           padding: tuple[int, int]) -> np.ndarray:
    """Cross-correlation, as torch.

    y[o,i,j] = b[o] + sum_{c,di,dj} w[o,c,di,dj] x[c, i*sh+di-ph, j*sw+dj-pw] (zero padding).
    """
    (sh, sw), (ph, pw) = stride, padding
    xp = np.pad(x, ((0, 0), (ph, ph), (pw, pw)))
    cout, cin, kh, kw = weight.shape
    ho = (xp.shape[1] - kh) // sh + 1
    wo = (xp.shape[2] - kw) // sw + 1
    y = np.zeros((cout, ho, wo))
    for di in range(kh):
        for dj in range(kw):
            patch = xp[:, di: di + sh * (ho - 1) + 1: sh, dj: dj + sw * (wo - 1) + 1: sw]
            y += np.einsum("oc,chw->ohw", weight[:, :, di, dj], patch)
    return y + bias[:, None, None]


def eval_poly_op(op: Op, x: np.ndarray) -> tuple[np.ndarray, int]:
    """A poly op on x; also the count of inputs outside its interval."""
    a, b = op.attrs["interval"]
    u = op.attrs["input_scale"] * x
    outside = int(np.count_nonzero((u < a) | (u > b)))
    coeffs = np.asarray(op.attrs["coeffs"], float)
    if op.attrs["basis"] == "power":
        return polys.eval_power(coeffs, u), outside
    return np.polynomial.chebyshev.chebval((2 * u - a - b) / (b - a), coeffs), outside


def eval_relu_op(op: Op, x: np.ndarray) -> tuple[np.ndarray, int]:
    """A relu_compare op on x; also the count of |x / scale| > 1."""
    s = op.attrs["scale"]
    outside = int(np.count_nonzero(np.abs(x) > s))
    return polys.relu_by_comparator(x, s, op.attrs["stages"]), outside


def apply_op(op: Op, x: np.ndarray) -> tuple[np.ndarray, int]:
    """One op on one sample; returns its output and its out-of-interval count."""
    if op.kind == "conv2d":
        return conv2d(x, op.arrays["weight"], op.arrays["bias"], tuple(op.attrs["stride"]),
                      tuple(op.attrs["padding"])), 0
    if op.kind == "dense":
        return op.arrays["weight"] @ x + op.arrays["bias"], 0
    if op.kind == "poly":
        return eval_poly_op(op, x)
    if op.kind == "relu_compare":
        return eval_relu_op(op, x)
    if op.kind == "flatten":
        return x.reshape(-1), 0
    if op.kind == "reshape":
        return x.reshape(op.attrs["shape"]), 0
    return x, 0


def approximates(op: Op) -> bool:
    """Whether `op` stands in for another function only inside its interval."""
    return op.kind == "relu_compare" or (op.kind == "poly" and op.attrs["max_error"] != 0.0)


def untrusted(program: Program, result: PlainResult) -> dict[str, int]:
    """The ops of `result` that `approximate` with inputs outside their interval: counts."""
    return {op.name: result.out_of_range[op.name] for op in program.ops
            if approximates(op) and result.out_of_range.get(op.name)}


def run(program: Program, x: np.ndarray, keep_layers: bool = False,
        warn: bool = True) -> PlainResult:
    """Evaluate `program` on one input of shape `program.input_shape`."""
    program.validate()
    x = np.asarray(x, dtype=float)
    if x.shape != tuple(program.input_shape):
        raise ValueError(f"input shape {x.shape} != Program input shape {program.input_shape}")
    result = PlainResult(output=x)
    for op in program.ops:
        size = x.size
        x, outside = apply_op(op, x)
        if op.kind in ("poly", "relu_compare"):
            result.inputs[op.name] = size
            result.out_of_range[op.name] = outside
        if keep_layers:
            result.layers[op.name] = x.copy()
    result.output = x
    bad = untrusted(program, result)
    if warn and bad:
        detail = ", ".join(f"{k}: {v}" for k, v in bad.items())
        warnings.warn(f"activation inputs outside their calibrated interval ({detail})",
                      RuntimeWarning, stacklevel=2)
    return result


def interval_report(program: Program, frames: np.ndarray) -> dict[str, Any]:
    """How often each activation's inputs leave its calibrated interval over `frames`
    (N, *input_shape): {"frames", "frames_outside", "layers": {op: {"approximates",
    "outside", "inputs", "fraction"}}}, the fraction being outside / inputs over all frames;
    `frames_outside` counts the frames with an input outside the interval of an op that
    `approximates` (there a polynomial of high degree can diverge, and every later layer
    with it)."""
    outside: dict[str, int] = {}
    inputs: dict[str, int] = {}
    frames_outside = 0
    with np.errstate(all="ignore"):  # a diverging polynomial overflows: counted, not warned
        for x in frames:
            res = run(program, x, warn=False)
            frames_outside += bool(untrusted(program, res))
            for name, n in res.inputs.items():
                inputs[name] = inputs.get(name, 0) + n
                outside[name] = outside.get(name, 0) + res.out_of_range[name]
    return {"frames": len(frames), "frames_outside": frames_outside,
            "layers": {op.name: {"approximates": approximates(op), "outside": outside[op.name],
                                 "inputs": inputs[op.name],
                                 "fraction": outside[op.name] / inputs[op.name]}
                       for op in program.ops if op.name in inputs}}


def run_exact(program: Program, x: np.ndarray) -> np.ndarray:
    """The same network with exact activations (ReLU, or the function a poly `replaces`)."""
    exact = {"relu": lambda v: np.maximum(v, 0.0), "tanh": np.tanh,
             "sigmoid": lambda v: 1 / (1 + np.exp(-v)), "square": np.square}
    x = np.asarray(x, dtype=float)
    for op in program.ops:
        if op.kind == "relu_compare":
            x = np.maximum(x, 0.0)
        elif op.kind == "poly" and op.attrs.get("replaces") in exact:
            x = exact[op.attrs["replaces"]](x)
        else:
            x, _ = apply_op(op, x)
    return x
