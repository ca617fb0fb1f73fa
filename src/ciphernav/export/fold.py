"""BatchNorm folding: an affine normalisation after a linear map is a linear map.

For y = gamma (W x + b - mu) / sqrt(var + eps) + beta, with k = gamma / sqrt(var + eps) per
output channel: W' = k W and b' = k (b - mu) + beta (Ioffe and Szegedy 2015, in eval mode).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from torch import nn

#: the normalisations folded into the Conv2d or Linear before them
BATCHNORMS = (nn.BatchNorm1d, nn.BatchNorm2d)
BatchNorm = nn.BatchNorm1d | nn.BatchNorm2d
#: layers that compute nothing at inference (eval mode) and are dropped before export
PASS_THROUGH = (nn.Identity, nn.Dropout)


def following_batchnorm(layers: Sequence[nn.Module], i: int) -> BatchNorm | None:
    """The BatchNorm right after `layers[i]`, to be folded into it, or None."""
    nxt = layers[i + 1] if i + 1 < len(layers) else None
    return nxt if isinstance(nxt, BATCHNORMS) else None


def _bn_scale_shift(bn: BatchNorm) -> tuple[np.ndarray, np.ndarray]:
    if bn.running_var is None or bn.running_mean is None:
        raise ValueError("a BatchNorm without running statistics (track_running_stats=False) "
                         "normalises by each batch and has no fixed affine form to fold")
    var = bn.running_var.detach().double().numpy()
    mean = bn.running_mean.detach().double().numpy()
    gamma = bn.weight.detach().double().numpy() if bn.weight is not None else np.ones_like(var)
    beta = bn.bias.detach().double().numpy() if bn.bias is not None else np.zeros_like(var)
    k = gamma / np.sqrt(var + bn.eps)
    return k, beta - k * mean


def linear_weights(layer: nn.Conv2d | nn.Linear) -> tuple[np.ndarray, np.ndarray]:
    """(weight, bias) of a Conv2d or Linear as float64 arrays (bias zeros when absent)."""
    w = layer.weight.detach().double().numpy()
    b = layer.bias.detach().double().numpy() if layer.bias is not None else np.zeros(w.shape[0])
    return w, b


def fold_batchnorm(
    layer: nn.Conv2d | nn.Linear, bn: BatchNorm | None
) -> tuple[np.ndarray, np.ndarray]:
    """(weight, bias) of `layer` followed by `bn` (its running statistics), as one layer."""
    w, b = linear_weights(layer)
    if bn is None:
        return w, b
    if bn.num_features != w.shape[0]:
        raise ValueError(f"BatchNorm over {bn.num_features} features follows a layer with "
                         f"{w.shape[0]} outputs")
    k, shift = _bn_scale_shift(bn)
    shape = (-1,) + (1,) * (w.ndim - 1)
    return w * k.reshape(shape), k * b + shift
