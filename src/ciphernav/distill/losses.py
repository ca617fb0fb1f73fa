"""Distillation losses: cosine (latent direction) and variance-normalised MSE (action)."""

from __future__ import annotations

import torch
from torch import nn


def cosine_loss(pred: torch.Tensor, target: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """Mean over the batch of 1 - cos(pred_i, target_i) (0 when aligned, 2 when opposite)."""
    return (1.0 - nn.functional.cosine_similarity(pred, target, dim=-1, eps=eps)).mean()


def normalized_mse(pred: torch.Tensor, target: torch.Tensor, variance: torch.Tensor,
                   weights: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over components of MSE_j / variance_j: on a batch, the mean of (1 - R2_j); with
    `weights`, the weighted mean sum_j w_j MSE_j / var_j / sum_j w_j.

    A plain MSE weighs each action component by its spread; the vertical command varies half as
    much as the lateral one, so a plain MSE all but ignores it while R2
    (`ciphernav.metrics.r2`, per column) counts both equally.
    """
    per = ((pred - target) ** 2).mean(dim=0) / variance
    return per.mean() if weights is None else (per * weights).sum() / weights.sum()
