"""What a network costs in plaintext: parameters and multiply-accumulates per decision."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from ciphernav.models.poly import PolyActivation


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
