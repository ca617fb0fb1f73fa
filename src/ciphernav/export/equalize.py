"""Per-channel ReLU range equalisation: the same network, each ReLU channel on its own scale.

A ReLU becomes x (1 + S(x / s)) / 2 with one comparator scale s per layer (`to_program`), the
largest |x| of any channel. A comparator is accurate away from 0 relative to s, so a channel
whose inputs span a quarter of the widest one's sees a quarter of the comparator's accurate
region, and the layer needs more levels for the same mean error. ReLU is positively
homogeneous, ReLU(x) = s_c ReLU(x / s_c) for s_c > 0, so dividing channel c's pre-activation by
a scale s_c from its calibrated range (folded into the Conv2d or Linear before the ReLU, or
into the affine of the BatchNorm that follows it) and multiplying the next linear map's inputs
from channel c by s_c computes the same function, at no cost in levels: cross-layer range
equalisation (Nagel et al., "Data-Free Quantization Through Weight Equalization and Bias
Correction", ICCV 2019, Sec. 4.1), here with the ranges of calibration data rather than of
the weights.

One channel's largest input is a much noisier statistic than a layer's: over 200 held-out
frames the Student2 and Teacher channels reached up to 1.2x (convolutions) and 1.7x (dense
layers) of their calibrated ranges, where the layer-wide maximum stayed within 1.07x, and a
composite comparator diverges just past |t| = 1 (at 1.02-1.06 for compositions of g stages).
So a channel's scale is `HEADROOM` times its range, never above the layer's range:
s_c = min(r_max, HEADROOM r_c). Channels at least 1 / HEADROOM as wide as the widest keep the
layer's scale; narrower ones gain up to their ratio.

Measured on the shipped networks (`bench/plain_accuracy.py --equalize off --equalize on`, 200
held-out frames; `bench/results/plain_accuracy_{student2,teacher}_equalize.json`): Student2
at the default target 47 -> 45 levels but R2 against torch 0.99948 -> 0.99772, at
`relu_target_mae` 0.015 44 -> 43 levels and 0.99008 -> 0.99387; the Teacher 72 -> 71 levels
and 0.99411 -> 0.99025; tighter targets with it never reach the default's R2 (0.99937 at its
depth 47). Fewer levels for the same calibration error, not for the same held-out accuracy, and
no ring change: off by default (`ExportConfig.relu_equalize`).

A ReLU is equalised when it sits between a producer (Conv2d or Linear, with at most an affine
BatchNorm after it) and a consumer (Conv2d, Linear, or Flatten then Linear); any other ReLU
keeps its layer-wide scale. The comparator's error is then measured back in the network's
own units (each sample times its channel's s_c, `Equalised.scales`), so `relu_target_mae`
means what it meant before.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ciphernav.export.fold import BATCHNORMS, BatchNorm

LINEAR = (nn.Conv2d, nn.Linear)
Linear = nn.Conv2d | nn.Linear
#: a channel's scale over its calibrated range (held-out inputs reached 1.7x of it)
HEADROOM = 1.8


@dataclass(frozen=True)
class Equalised:
    """The rewritten layers (copies; the originals are untouched) and, for each equalised
    ReLU's index in them, its per-channel scales s_c (one per channel, all > 0)."""

    layers: list[nn.Module]
    scales: dict[int, np.ndarray]


def _producer(layers: Sequence[nn.Module], i: int) -> tuple[Linear, BatchNorm | None] | None:
    """(linear map, BatchNorm or None) feeding the ReLU at `i`, when it can absorb 1 / s_c."""
    prev = layers[i - 1] if i >= 1 else None
    if isinstance(prev, LINEAR):
        return prev, None
    before = layers[i - 2] if i >= 2 else None
    if isinstance(prev, BATCHNORMS) and prev.affine and isinstance(before, LINEAR):
        return before, prev
    return None


def _consumer(layers: Sequence[nn.Module], i: int) -> Linear | None:
    """The linear map reading the ReLU at `i` (through a Flatten), when it can absorb s_c."""
    nxt = layers[i + 1] if i + 1 < len(layers) else None
    if isinstance(nxt, LINEAR):
        return nxt
    after = layers[i + 2] if i + 2 < len(layers) else None
    if isinstance(nxt, nn.Flatten) and isinstance(after, nn.Linear):
        return after
    return None


def channel_scales(seen: np.ndarray) -> np.ndarray:
    """s_c = min(r_max, HEADROOM r_c) of a calibrated batch's channel ranges (module doc)."""
    r = channel_ranges(seen)
    return np.minimum(r.max(), HEADROOM * r)


def channel_ranges(seen: np.ndarray) -> np.ndarray:
    """The largest |x| of each channel (axis 1) of a calibrated batch; 1 for a channel that is
    never nonzero (its scale is then irrelevant)."""
    x = np.abs(np.asarray(seen, dtype=np.float64))
    s = x.reshape(x.shape[0], x.shape[1], -1).max(axis=(0, 2))
    return np.where(s > 0, s, 1.0)


@torch.no_grad()
def _divide_outputs(linear: Linear, bn: BatchNorm | None, s: np.ndarray) -> None:
    t = torch.as_tensor(1.0 / s, dtype=torch.float32)
    weight, bias = (bn.weight, bn.bias) if bn is not None else (linear.weight, linear.bias)
    weight.mul_(t.reshape((-1,) + (1,) * (weight.dim() - 1)))
    if bias is not None:
        bias.mul_(t)


@torch.no_grad()
def _multiply_inputs(consumer: Linear, s: np.ndarray) -> None:
    w: torch.Tensor = consumer.weight
    t = torch.as_tensor(s, dtype=torch.float32)
    if isinstance(consumer, nn.Conv2d):
        w.mul_(t.reshape(1, -1, 1, 1))
    else:  # a Linear; after a Flatten torch orders inputs channel-major, c * (H * W) + position
        w.view(int(w.shape[0]), len(s), -1).mul_(t.reshape(1, -1, 1))


def equalise_relus(layers: Sequence[nn.Module], inputs: Sequence[np.ndarray]) -> Equalised:
    """Equalise every ReLU of `layers` that a producer and a consumer surround (module doc).

    `inputs[i]` is the calibrated input of `layers[i]` (`to_program.calibrate`). Each ReLU's
    scales come from its own inputs; rescaling one ReLU leaves every other layer's input as it
    was (the consumer undoes it), so one calibration serves them all.
    """
    out = [copy.deepcopy(m) for m in layers]
    scales: dict[int, np.ndarray] = {}
    for i, m in enumerate(out):
        if not isinstance(m, nn.ReLU):
            continue
        producer, consumer = _producer(out, i), _consumer(out, i)
        if producer is None or consumer is None:
            continue
        s = channel_scales(inputs[i])
        _divide_outputs(*producer, s)
        _multiply_inputs(consumer, s)
        scales[i] = s
    return Equalised(out, scales)


def sample_scales(scales: np.ndarray, shape: Sequence[int]) -> np.ndarray:
    """Each element's channel scale for a batch of `shape` (N, C, ...), flattened in order."""
    c = (1, len(scales)) + (1,) * (len(shape) - 2)
    return np.broadcast_to(np.asarray(scales).reshape(c), tuple(shape)).ravel()
