"""A torch network, as its sequence of leaf layers, into a Program.

Linear maps (Conv2d, Linear) absorb the BatchNorm that follows them. Activations become the
polynomials the encrypted run evaluates, from the ranges seen on calibration data:

- ReLU: x (1 + S(x / s)) / 2 with S a composite sign polynomial (Cheon et al. 2019, the paper's
  CompG), s = the largest |x| on calibration data times `margin`;
- tanh: the paper's degree-7 odd polynomial on [-2, 2] when the calibrated inputs stay inside
  it; otherwise (tanh is not scale-invariant) the lowest-degree Chebyshev interpolant on the
  calibrated interval (widened by `tanh_margin`) whose error there is below `tanh_tolerance`.
  Such an interpolant of high degree diverges just outside its interval, so a wider margin
  trades degree (levels) for held-out inputs that stay inside;
- a polynomial activation trained in place (`models.poly.PolyActivation`): its own
  coefficients on its own interval.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from ciphernav.export.fold import BATCHNORMS, PASS_THROUGH, fold_batchnorm, following_batchnorm
from ciphernav.fhe import polys
from ciphernav.fhe import program as prog
from ciphernav.models.poly import PolyActivation


class ExportError(ValueError):
    """The network holds a layer or an order of layers a Program cannot express."""


@dataclass
class ExportReport:
    """What the export chose for each activation, with its calibrated range."""

    layers: list[dict[str, Any]] = field(default_factory=list)


def leaf_layers(model: nn.Module) -> list[nn.Module]:
    """The leaf modules of `model` in registration order (the forward order of Sequentials)."""
    return [m for m in model.modules() if not list(m.children())]


@torch.no_grad()
def calibrate(layers: Sequence[nn.Module], x: np.ndarray) -> list[np.ndarray]:
    """Run `x` through `layers` in eval mode; every layer's input, as float64 arrays."""
    h = torch.as_tensor(np.asarray(x), dtype=torch.float32)
    inputs = []
    for layer in layers:
        layer.eval()
        inputs.append(h.double().numpy())
        h = layer(h)
    inputs.append(h.double().numpy())
    return inputs


def _tanh_op(name: str, samples: np.ndarray, margin: float, tol: float,
             rng: tuple[float, float]) -> tuple[prog.Op, dict[str, Any]]:
    lo, hi = polys.TANH_PAPER_INTERVAL
    m = float(np.abs(samples).max()) * margin
    if m <= hi:
        x = np.linspace(lo, hi, 4001)
        err = float(np.abs(polys.eval_power(polys.TANH_PAPER, x) - np.tanh(x)).max())
        op = prog.poly(name, list(polys.TANH_PAPER), (lo, hi), "power", 1.0, "tanh", err, rng)
        return op, {"approximation": "paper degree-7 on [-2, 2]", "degree": 7, "max_error": err}
    for degree in range(3, 128, 2):
        coeffs, err = polys.fit_chebyshev(np.tanh, -m, m, degree)
        if err < tol:
            op = prog.poly(name, list(coeffs), (-m, m), "chebyshev", 1.0, "tanh", err, rng)
            return op, {"approximation": f"Chebyshev degree {degree} on [{-m:.3g}, {m:.3g}]",
                        "degree": degree, "max_error": err}
    raise ExportError(f"{name}: no tanh polynomial below {tol} on [-{m:.3g}, {m:.3g}]")


def export_layers(
    layers: Sequence[nn.Module],
    input_shape: Sequence[int],
    calibration: np.ndarray,
    margin: float = 1.1,
    tanh_tolerance: float = 1e-3,
    relu_target_mae: float = 0.005,
    max_relu_samples: int = 200_000,
    tanh_margin: float | None = None,
) -> tuple[prog.Program, ExportReport]:
    """The Program of `layers` applied in order to inputs of `input_shape`.

    `calibration` is a batch (N, *input_shape) of inputs as the network sees them (pixels in
    [0, 1]); every activation's interval comes from it, widened by `margin` (tanh's by
    `tanh_margin` when given).
    """
    layers = [m for m in layers if not isinstance(m, PASS_THROUGH)]
    calibration = np.asarray(calibration, dtype=np.float64)
    if calibration.ndim != len(input_shape) + 1 or calibration.shape[1:] != tuple(input_shape):
        raise ExportError(f"calibration batch must have shape (N, *{tuple(input_shape)}), "
                          f"got {calibration.shape}")
    inputs = calibrate(layers, calibration)
    ops: list[prog.Op] = []
    report = ExportReport()
    counts: dict[str, int] = {}
    rng_gen = np.random.default_rng(0)

    def fresh(kind: str) -> str:
        counts[kind] = counts.get(kind, 0) + 1
        return f"{kind}{counts[kind]}"

    i = 0
    while i < len(layers):
        layer, seen = layers[i], inputs[i]
        rng = (float(seen.min()), float(seen.max()))
        bn = following_batchnorm(layers, i)
        if isinstance(layer, nn.Conv2d):
            if layer.groups != 1 or layer.dilation != (1, 1) or layer.padding_mode != "zeros":
                raise ExportError(f"Conv2d {i}: only groups=1, dilation=1, zero padding")
            if isinstance(layer.padding, str):
                raise ExportError(f"Conv2d {i}: string padding {layer.padding!r} not supported")
            w, b = fold_batchnorm(layer, bn)
            stride, padding = layer.stride, layer.padding
            ops.append(prog.conv2d(fresh("conv"), w, b, (stride[0], stride[1]),
                                   (padding[0], padding[1]), rng))
        elif isinstance(layer, nn.Linear):
            w, b = fold_batchnorm(layer, bn)
            ops.append(prog.dense(fresh("dense"), w, b, rng))
        elif isinstance(layer, BATCHNORMS):
            raise ExportError(f"layer {i}: BatchNorm must follow a Conv2d or Linear to be folded")
        elif isinstance(layer, nn.Flatten):
            ops.append(prog.flatten(fresh("flatten")))
        elif isinstance(layer, nn.ReLU):
            name = fresh("relu")
            flat: np.ndarray = seen.ravel()
            if flat.size > max_relu_samples:
                flat = rng_gen.choice(flat, max_relu_samples, replace=False)
            scale = float(np.abs(seen).max()) * margin or 1.0
            choice = polys.choose_comparator(flat, scale, relu_target_mae)
            ops.append(prog.relu_compare(name, scale, choice.stages, rng))
            report.layers.append({"op": name, "replaces": "relu", "input_range": rng,
                                  "scale": scale, "approximation": choice.name,
                                  "depth": choice.depth, "mae": choice.mae,
                                  "max_error": choice.max_error})
        elif isinstance(layer, nn.Tanh):
            name = fresh("tanh")
            op, info = _tanh_op(name, seen, tanh_margin or margin, tanh_tolerance, rng)
            ops.append(op)
            report.layers.append({"op": name, "replaces": "tanh", "input_range": rng, **info})
        elif isinstance(layer, PolyActivation):
            name = fresh("poly")
            spec = layer.spec()
            (lo, hi), coeffs = (float(v) for v in spec["interval"]), spec["coeffs"]
            ops.append(prog.poly(name, coeffs, (lo, hi), "power", 1.0, spec["kind"], 0.0, rng))
            inside = float(np.mean((seen >= lo) & (seen <= hi)))
            report.layers.append({"op": name, "replaces": spec["kind"],
                                  "input_range": rng, "interval": [lo, hi],
                                  "degree": len(coeffs) - 1, "inside_fraction": inside})
        else:
            raise ExportError(f"layer {i} ({type(layer).__name__}) has no Program form")
        i += 2 if bn is not None else 1
    ops.append(prog.output())
    program = prog.Program(tuple(int(s) for s in input_shape), ops)
    program.validate()
    return program, report
