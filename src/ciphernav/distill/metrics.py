"""Figures of merit: MAE, cosine loss, parameter and multiply-accumulate counts (R2 is
`ciphernav.metrics.r2`)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn


def mae(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean absolute error over all entries."""
    y_true, y_pred = np.asarray(y_true, np.float64), np.asarray(y_pred, np.float64)
    if y_true.shape != y_pred.shape:
        raise ValueError(f"shapes differ: {y_true.shape} vs {y_pred.shape}")
    return float(np.mean(np.abs(y_true - y_pred)))


def cosine_loss(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Mean over the batch of 1 - cos(pred_i, target_i) (0 when aligned, 2 when opposite)."""
    return (1.0 - nn.functional.cosine_similarity(pred, target, dim=-1, eps=eps)).mean()


def normalized_mse(pred: torch.Tensor, target: torch.Tensor, variance: torch.Tensor
                   ) -> torch.Tensor:
    """Mean over components of MSE_j / variance_j: on a batch, the mean of (1 - R2_j).

    A plain MSE weighs each action component by its spread; the vertical command varies half as
    much as the lateral one, so a plain MSE all but ignores it while R2
    (`ciphernav.metrics.r2`, per column) counts both equally.
    """
    return (((pred - target) ** 2).mean(dim=0) / variance).mean()


def count_params(module: nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))


def count_macs(module: nn.Module, input_shape: Sequence[int], call=None) -> dict[str, int]:
    """Multiply-accumulates of one decision (batch 1): convolutions and linear layers.

    BatchNorm is not counted (it folds into the layer before); activations are reported as the
    number of elementwise activation evaluations (`activations`). `call(module, x)` runs the
    forward (default `module(x)`).
    """
    counts = {"conv": 0, "linear": 0, "activations": 0}
    hooks = []

    def conv_hook(m: nn.Conv2d, inp, out) -> None:
        k = m.kernel_size[0] * m.kernel_size[1] * (m.in_channels // m.groups)
        counts["conv"] += int(out[0].numel() * k)

    def linear_hook(m: nn.Linear, inp, out) -> None:
        counts["linear"] += int(m.in_features * m.out_features)

    def act_hook(m: nn.Module, inp, out) -> None:
        counts["activations"] += int(out[0].numel())

    from ciphernav.models.poly import PolyActivation

    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            hooks.append(m.register_forward_hook(conv_hook))
        elif isinstance(m, nn.Linear):
            hooks.append(m.register_forward_hook(linear_hook))
        elif isinstance(m, (nn.ReLU, nn.Tanh, PolyActivation)):
            hooks.append(m.register_forward_hook(act_hook))
    was_training = module.training
    module.eval()
    try:
        with torch.no_grad():
            x = torch.zeros(1, *input_shape)
            (call or (lambda mod, t: mod(t)))(module, x)
    finally:
        for h in hooks:
            h.remove()
        module.train(was_training)
    counts["total"] = counts["conv"] + counts["linear"]
    return counts
