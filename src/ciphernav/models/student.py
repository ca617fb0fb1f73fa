"""Student networks of the two-step distillation (the paper's Student1 and Student2).

Every network here is a `ConvPolicyNet`: convolution blocks (Conv2d, BatchNorm2d, ReLU), the
linear block (Linear, BatchNorm1d, ReLU) giving the features, a tanh trunk giving the 64-d
latent, and the action mean layer `action_net` (Linear(64, 2)), as in the teacher.

- the teacher export: the teacher's three convolution blocks, features 512, trunk (64, 64);
- Student1: one convolution block (F filters, kernel 8, stride 4), features 512 and the
  teacher's trunk and action layer unchanged (the paper's first step);
- Student2: the same single convolution block and a narrower linear block and trunk (e.g.
  features 128, trunk (32, 64)), distilled from Student1.

Forward contract: images scaled to [0, 1], shape (B, 1, 50, 150) -> the library's deterministic
action clip(action_net(latent), -1, 1), shape (B, 2). `features(x)` and `latent(x)` give the
intermediate outputs; `latent_and_features(x)` both at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from ciphernav.models.teacher import (
    FEATURES_DIM,
    INPUT_SHAPE,
    LATENT_DIM,
    TEACHER_CONVS,
    ConvFeatureExtractor,
    SharedTrunk,
)

ACTION_DIM = 2


class TanhTrunk(nn.Module):
    """Linear + Tanh layers; with dims (64, 64) its state matches the teacher's `SharedTrunk`."""

    def __init__(self, features_dim: int, dims: Sequence[int] = (LATENT_DIM, LATENT_DIM)) -> None:
        super().__init__()
        self.dims = tuple(int(d) for d in dims)
        if not self.dims:
            raise ValueError("the trunk needs at least one layer")
        layers: list[nn.Module] = []
        d_in = int(features_dim)
        for d in self.dims:
            layers += [nn.Linear(d_in, d), nn.Tanh()]
            d_in = d
        self.net = nn.Sequential(*layers)
        self.latent_dim = self.dims[-1]

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.net(features)


class ConvPolicyNet(nn.Module):
    """Convolution blocks -> linear block (features) -> tanh trunk (latent) -> action mean."""

    def __init__(
        self,
        convs: Sequence[Sequence[int]] = TEACHER_CONVS,
        features_dim: int = FEATURES_DIM,
        trunk_dims: Sequence[int] = (LATENT_DIM, LATENT_DIM),
        input_shape: Sequence[int] = INPUT_SHAPE,
        action_dim: int = ACTION_DIM,
    ) -> None:
        super().__init__()
        convs_t = tuple((int(f), int(k), int(s)) for f, k, s in convs)
        self.arch: dict[str, Any] = {
            "convs": [list(c) for c in convs_t],
            "features_dim": int(features_dim),
            "trunk_dims": [int(d) for d in trunk_dims],
            "input_shape": [int(v) for v in input_shape],
            "action_dim": int(action_dim),
        }
        self.extractor = ConvFeatureExtractor(convs_t, features_dim, input_shape)
        self.trunk = TanhTrunk(features_dim, trunk_dims)
        self.action_net = nn.Linear(self.trunk.latent_dim, action_dim)

    @property
    def latent_dim(self) -> int:
        return self.trunk.latent_dim

    def features(self, x: torch.Tensor) -> torch.Tensor:
        return self.extractor(x)

    def latent(self, x: torch.Tensor) -> torch.Tensor:
        return self.trunk(self.extractor(x))

    def latent_and_features(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        f = self.extractor(x)
        return self.trunk(f), f

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.action_net(self.latent(x)), -1.0, 1.0)


def student_convs(filters: int = 32, kernel: int = 8, stride: int = 4) -> tuple[tuple[int, ...]]:
    """The students' single convolution block: (filters, kernel, stride)."""
    if filters < 1 or kernel < 1 or stride < 1:
        raise ValueError(f"filters, kernel and stride must be >= 1, got {filters, kernel, stride}")
    return ((int(filters), int(kernel), int(stride)),)


def teacher_export(
    extractor: ConvFeatureExtractor, trunk: SharedTrunk, action_net: nn.Linear
) -> ConvPolicyNet:
    """A plain-torch copy of the teacher's actor (extractor, trunk, action mean layer)."""
    net = ConvPolicyNet(extractor.convs_spec, extractor.features_dim,
                        (trunk.latent_dim, trunk.latent_dim), extractor.input_shape,
                        action_net.out_features)
    net.extractor.load_state_dict(extractor.state_dict())
    net.trunk.load_state_dict(trunk.state_dict())
    net.action_net.load_state_dict(action_net.state_dict())
    return net.eval()


def student1(
    teacher: ConvPolicyNet, filters: int = 32, kernel: int = 8, stride: int = 4
) -> ConvPolicyNet:
    """Student1: one convolution block, the teacher's feature width, trunk and action layer.

    The trunk and action layer are copied from `teacher` and frozen (requires_grad False).
    """
    net = ConvPolicyNet(student_convs(filters, kernel, stride), teacher.arch["features_dim"],
                        teacher.arch["trunk_dims"], teacher.arch["input_shape"],
                        teacher.arch["action_dim"])
    net.trunk.load_state_dict(teacher.trunk.state_dict())
    net.action_net.load_state_dict(teacher.action_net.state_dict())
    for p in [*net.trunk.parameters(), *net.action_net.parameters()]:
        p.requires_grad_(False)
    return net


def student2(
    filters: int = 32, kernel: int = 8, stride: int = 4, features_dim: int = 128,
    trunk_hidden: int = 32, latent_dim: int = LATENT_DIM,
) -> ConvPolicyNet:
    """Student2: one convolution block, a narrower linear block and trunk, a 64-d latent."""
    return ConvPolicyNet(student_convs(filters, kernel, stride), features_dim,
                         (trunk_hidden, latent_dim))
