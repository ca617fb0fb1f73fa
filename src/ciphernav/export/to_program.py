"""A torch network, as its sequence of leaf layers, into a Program.

Each torch layer type maps to its op through one table, `EXPORTERS` (type, op name prefix,
exporter); identities and dropout are skipped. Linear maps (Conv2d, Linear) absorb the
BatchNorm that follows them. Activations become the polynomials the encrypted run evaluates,
from the ranges seen on calibration data:

- ReLU: x (1 + S(x / s)) / 2 with S a composite sign polynomial (Cheon et al. 2019, the paper's
  CompG), s = the largest |x| on calibration data times `margin`; with `relu_equalize`, narrow
  channels first divided by their own scale and the next linear map multiplied back
  (`export.equalize`: the same function, a shallower comparator for the same mean error);
- tanh: the paper's degree-7 odd polynomial on [-2, 2] when the calibrated inputs stay inside
  it; otherwise (tanh is not scale-invariant) the lowest-degree Chebyshev interpolant on the
  calibrated interval (widened by `tanh_margin`) whose error there is below `tanh_tolerance`.
  Such an interpolant of high degree diverges just outside its interval, so a wider margin
  trades degree (levels) for held-out inputs that stay inside;
- a polynomial activation trained in place (`models.poly.PolyActivation`): its own
  coefficients on its own interval.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from ciphernav.export.equalize import equalise_relus, sample_scales
from ciphernav.export.fold import (
    BATCHNORMS,
    PASS_THROUGH,
    BatchNorm,
    fold_batchnorm,
    following_batchnorm,
)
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


@dataclass(frozen=True)
class ExportSettings:
    """How activations are approximated (see `export_layers`)."""

    margin: float = 1.1
    tanh_tolerance: float = 1e-3
    relu_target_mae: float = 0.005
    max_relu_samples: int = 200_000
    tanh_margin: float | None = None


@dataclass
class Layer:
    """One torch layer as an exporter sees it: its position, its calibrated input, the
    BatchNorm that follows it (folded by linear layers), the op name it gets, and for an
    equalised ReLU its channels' scales (`export.equalize`)."""

    index: int
    module: nn.Module
    seen: np.ndarray
    bn: BatchNorm | None
    name: str
    channel_scales: np.ndarray | None = None

    @property
    def input_range(self) -> tuple[float, float]:
        return (float(self.seen.min()), float(self.seen.max()))


#: an exporter: the layer's op and its row of the export report (None: nothing to report)
Exporter = Callable[[Layer, ExportSettings, np.random.Generator],
                    tuple[prog.Op, dict[str, Any] | None]]


def _conv(layer: Layer, cfg: ExportSettings, rng: np.random.Generator
          ) -> tuple[prog.Op, dict[str, Any] | None]:
    m, i = layer.module, layer.index
    if not isinstance(m, nn.Conv2d):  # EXPORTERS sends only Conv2d here
        raise ExportError(f"layer {i} ({type(m).__name__}) is not a Conv2d")
    if m.groups != 1 or m.dilation != (1, 1) or m.padding_mode != "zeros":
        raise ExportError(f"Conv2d {i}: only groups=1, dilation=1, zero padding")
    if isinstance(m.padding, str):
        raise ExportError(f"Conv2d {i}: string padding {m.padding!r} not supported")
    w, b = fold_batchnorm(m, layer.bn)
    stride, padding = m.stride, m.padding
    return prog.conv2d(layer.name, w, b, (stride[0], stride[1]), (padding[0], padding[1]),
                       layer.input_range), None


def _dense(layer: Layer, cfg: ExportSettings, rng: np.random.Generator
           ) -> tuple[prog.Op, dict[str, Any] | None]:
    m = layer.module
    if not isinstance(m, nn.Linear):  # EXPORTERS sends only Linear here
        raise ExportError(f"layer {layer.index} ({type(m).__name__}) is not a Linear")
    w, b = fold_batchnorm(m, layer.bn)
    return prog.dense(layer.name, w, b, layer.input_range), None


def _flatten(layer: Layer, cfg: ExportSettings, rng: np.random.Generator
             ) -> tuple[prog.Op, dict[str, Any] | None]:
    return prog.flatten(layer.name), None


def _relu(layer: Layer, cfg: ExportSettings, rng: np.random.Generator
          ) -> tuple[prog.Op, dict[str, Any] | None]:
    seen, name, span = layer.seen, layer.name, layer.input_range
    flat: np.ndarray = seen.ravel()
    scales = layer.channel_scales
    units = None if scales is None else sample_scales(scales, seen.shape)
    if flat.size > cfg.max_relu_samples:
        pick = rng.choice(flat.size, cfg.max_relu_samples, replace=False)
        flat, units = flat[pick], None if units is None else units[pick]
    scale = float(np.abs(seen).max()) * cfg.margin or 1.0
    choice = polys.choose_comparator(flat, scale, cfg.relu_target_mae, units=units)
    row = {"op": name, "replaces": "relu", "input_range": span, "scale": scale,
           "approximation": choice.name, "depth": choice.depth, "mae": choice.mae,
           "max_error": choice.max_error}
    if scales is not None:
        row["channel_scales"] = [float(scales.min()), float(scales.max())]
    return prog.relu_compare(name, scale, choice.stages, span), row


def _tanh(layer: Layer, cfg: ExportSettings, rng: np.random.Generator
          ) -> tuple[prog.Op, dict[str, Any] | None]:
    span = layer.input_range
    op, info = _tanh_op(layer.name, layer.seen, cfg.tanh_margin or cfg.margin,
                        cfg.tanh_tolerance, span)
    return op, {"op": layer.name, "replaces": "tanh", "input_range": span, **info}


def _poly_activation(layer: Layer, cfg: ExportSettings, rng: np.random.Generator
                     ) -> tuple[prog.Op, dict[str, Any] | None]:
    m = layer.module
    if not isinstance(m, PolyActivation):  # EXPORTERS sends only PolyActivation here
        raise ExportError(f"layer {layer.index} ({type(m).__name__}) is not a PolyActivation")
    spec, seen, span = m.spec(), layer.seen, layer.input_range
    (a, b), coeffs = (float(v) for v in spec["interval"]), spec["coeffs"]
    op = prog.poly(layer.name, coeffs, (a, b), "power", 1.0, spec["kind"], 0.0, span)
    inside = float(np.mean((seen >= a) & (seen <= b)))
    return op, {"op": layer.name, "replaces": spec["kind"], "input_range": span,
                "interval": [a, b], "degree": len(coeffs) - 1, "inside_fraction": inside}


#: torch layer type -> (op name prefix, exporter); the first type the layer is an instance of
EXPORTERS: tuple[tuple[type[nn.Module], str, Exporter], ...] = (
    (nn.Conv2d, "conv", _conv),
    (nn.Linear, "dense", _dense),
    (nn.Flatten, "flatten", _flatten),
    (nn.ReLU, "relu", _relu),
    (nn.Tanh, "tanh", _tanh),
    (PolyActivation, "poly", _poly_activation),
)


def _exporter(module: nn.Module, i: int) -> tuple[str, Exporter]:
    if isinstance(module, BATCHNORMS):
        raise ExportError(f"layer {i}: BatchNorm must follow a Conv2d or Linear to be folded")
    for kind, prefix, fn in EXPORTERS:
        if isinstance(module, kind):
            return prefix, fn
    raise ExportError(f"layer {i} ({type(module).__name__}) has no Program form")


def export_layers(
    layers: Sequence[nn.Module],
    input_shape: Sequence[int],
    calibration: np.ndarray,
    margin: float = 1.1,
    tanh_tolerance: float = 1e-3,
    relu_target_mae: float = 0.005,
    max_relu_samples: int = 200_000,
    tanh_margin: float | None = None,
    relu_equalize: bool = False,
) -> tuple[prog.Program, ExportReport]:
    """The Program of `layers` applied in order to inputs of `input_shape`.

    `calibration` is a batch (N, *input_shape) of inputs as the network sees them (pixels in
    [0, 1]); every activation's interval comes from it, widened by `margin` (tanh's by
    `tanh_margin` when given). With `relu_equalize` the ReLUs' narrow channels are first put on
    their own scale (`export.equalize`; `layers` themselves are not changed). Each layer
    becomes an op through `EXPORTERS`.
    """
    cfg = ExportSettings(margin, tanh_tolerance, relu_target_mae, max_relu_samples, tanh_margin)
    layers = [m for m in layers if not isinstance(m, PASS_THROUGH)]
    calibration = np.asarray(calibration, dtype=np.float64)
    if calibration.ndim != len(input_shape) + 1 or calibration.shape[1:] != tuple(input_shape):
        raise ExportError(f"calibration batch must have shape (N, *{tuple(input_shape)}), "
                          f"got {calibration.shape}")
    inputs = calibrate(layers, calibration)
    scales: dict[int, np.ndarray] = {}
    if relu_equalize:
        equalised = equalise_relus(layers, inputs)
        layers, scales = equalised.layers, equalised.scales
        inputs = calibrate(layers, calibration)
    ops: list[prog.Op] = []
    report = ExportReport()
    counts: dict[str, int] = {}
    rng = np.random.default_rng(0)
    i = 0
    while i < len(layers):
        prefix, export = _exporter(layers[i], i)
        counts[prefix] = counts.get(prefix, 0) + 1
        bn = following_batchnorm(layers, i)
        layer = Layer(i, layers[i], inputs[i], bn, f"{prefix}{counts[prefix]}", scales.get(i))
        op, row = export(layer, cfg, rng)
        ops.append(op)
        if row is not None:
            report.layers.append(row)
        i += 2 if bn is not None else 1
    ops.append(prog.output())
    program = prog.Program(tuple(int(s) for s in input_shape), ops)
    program.validate()
    return program, report
