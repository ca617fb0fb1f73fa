"""The oracle: evaluate a Program in numpy with the same polynomials the encrypted run uses.

Every encrypted layer is checked against this; each op's numpy form is its rule's `plain`
(`fhe.ops`). Activation inputs outside their polynomial's interval (poly: u = input_scale * x
outside [a, b]; relu_compare: |x / scale| > 1) are counted per op. Where the op approximates
another function (a comparator for ReLU, a fit of tanh), they are reported with a
RuntimeWarning, since there the approximation (and the encrypted run) is no longer
trustworthy; a trained polynomial activation (max_error 0) is the function itself, so its
interval is only the range it was trained on. `interval_report` gives those rates over many
frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ciphernav.fhe.ops import rule_of
from ciphernav.fhe.program import Op, Program


@dataclass
class PlainResult:
    """Output, every op's output (when asked), and per activation op the count of inputs
    outside its interval (`out_of_range`) out of all its inputs (`inputs`)."""

    output: np.ndarray
    layers: dict[str, np.ndarray] = field(default_factory=dict)
    out_of_range: dict[str, int] = field(default_factory=dict)
    inputs: dict[str, int] = field(default_factory=dict)


def approximates(op: Op) -> bool:
    """Whether `op` stands in for another function only inside its interval."""
    return rule_of(op).approximates(op)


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
        x, outside = rule_of(op).plain(op, x)  # outside: None unless an activation
        if outside is not None:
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
    x = np.asarray(x, dtype=float)
    for op in program.ops:
        x = rule_of(op).exact(op, x)
    return x
