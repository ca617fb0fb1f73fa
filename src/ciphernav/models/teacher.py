"""The paper's actor-critic network (its Fig. "Architecture of the original model").

Feature extractor: three convolution blocks (Conv2d, BatchNorm2d, ReLU) with 32, 64, 64 filters,
kernels 8, 4, 3 and strides 4, 2, 1, then a linear block (Linear to 512, BatchNorm1d, ReLU).
Fully connected part: two Linear(64) + Tanh layers shared by actor and critic, an action head
Linear(64, 2) and a value head Linear(64, 1) (the last two are built by the PPO library).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

INPUT_SHAPE = (1, 50, 150)
TEACHER_CONVS: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (64, 4, 2), (64, 3, 1))
FEATURES_DIM = 512
LATENT_DIM = 64


def conv_block(c_in: int, c_out: int, kernel: int, stride: int) -> nn.Sequential:
    """Conv2d (no padding) -> BatchNorm2d -> ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, kernel, stride), nn.BatchNorm2d(c_out), nn.ReLU()
    )


def conv_output_shape(
    input_shape: Sequence[int], convs: Sequence[tuple[int, int, int]]
) -> tuple[int, int, int]:
    """(channels, height, width) after unpadded convolutions `convs` of (filters, k, stride)."""
    c, h, w = input_shape
    for filters, k, s in convs:
        c, h, w = filters, (h - k) // s + 1, (w - k) // s + 1
        if h < 1 or w < 1:
            raise ValueError(f"convolutions {list(convs)} do not fit input {tuple(input_shape)}")
    return c, h, w


class ConvFeatureExtractor(nn.Module):
    """Convolution blocks, flatten, then the linear block Linear -> BatchNorm1d -> ReLU.

    Input: images scaled to [0, 1], shape (B, 1, 50, 150). Output: (B, features_dim).
    """

    def __init__(
        self,
        convs: Sequence[tuple[int, int, int]] = TEACHER_CONVS,
        features_dim: int = FEATURES_DIM,
        input_shape: Sequence[int] = INPUT_SHAPE,
    ) -> None:
        super().__init__()
        self.convs_spec = tuple((int(f), int(k), int(s)) for f, k, s in convs)
        self.input_shape = tuple(int(v) for v in input_shape)
        self.features_dim = int(features_dim)
        blocks, c_in = [], self.input_shape[0]
        for filters, k, s in self.convs_spec:
            blocks.append(conv_block(c_in, filters, k, s))
            c_in = filters
        self.cnn = nn.Sequential(*blocks, nn.Flatten())
        c, h, w = conv_output_shape(self.input_shape, self.convs_spec)
        self.n_flatten = c * h * w
        self.linear = nn.Sequential(
            nn.Linear(self.n_flatten, self.features_dim),
            nn.BatchNorm1d(self.features_dim),
            nn.ReLU(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.linear(self.cnn(x))


class SharedTrunk(nn.Module):
    """Two Linear(64) + Tanh layers shared by the actor and the critic."""

    def __init__(self, features_dim: int = FEATURES_DIM, hidden: int = LATENT_DIM) -> None:
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(features_dim, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh()
        )
        self.latent_dim = hidden

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)
