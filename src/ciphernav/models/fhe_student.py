"""The FHE-aware student: one leveled network from the encrypted frame to the action.

Layers (all plain modules, in this order, as `FHEStudent.layers()` lists them):

| name | module | depth |
|---|---|---|
| conv | Conv2d(1, F, k, s), no padding | 1 |
| bn1 | BatchNorm2d(F) (folds into conv) | 0 |
| act1 | PolyActivation quadratic a x^2 + b x + c on [-r1, r1] (where the teacher has ReLU) | 1 |
| flatten | (F, H', W') -> F*H'*W' (must fit `slots`) | 0 |
| fc1 | Linear(F*H'*W', hidden) | 1 |
| bn2 | BatchNorm1d(hidden) (folds into fc1) | 0 |
| act2 | PolyActivation quadratic on [-r2, r2] | 1 |
| fc2 | Linear(hidden, latent) | 1 |
| act3 | PolyActivation odd cubic c1 x + c3 x^3 on [-r3, r3] (where the teacher has tanh) | 2 |
| head | Linear(latent, action_dim): the action head folded in | 1 |

Total multiplicative depth 8 (each plaintext-weight layer 1; a quadratic 1 once its leading
coefficient and shift are folded into the neighbouring layers; the cubic 2), so it fits ring
2^14 at 128-bit security with no bootstrapping. With F=20, kernel 8, stride 4 the flattened
convolution output is 20 x 11 x 36 = 7920 values: one 8192-slot ciphertext.

`fc2=False` drops fc2 and act3: the latent is act2's output (so `latent`, by default, is
`hidden`; with fc2 it is 64, the teacher's) and the head reads it directly; distillation maps
it to the teacher's 64-d latent with a trained probe (`distill.fhe`). Depth 5 instead of 8:
the same ring 2^14 with a modulus chain of 6 primes instead of 9, so every operation before
the last layers is about a third cheaper, and two linear steps fewer. The cost model chose
this shape for the real-time student (F=16, kernel 6, stride 4, hidden 64: 16 x 12 x 37 =
7104 values, one ciphertext; bench/results/student_shapes.json).

The library's clip to [-1, 1] is left to the client after decryption (the environment clips too).

Forward contract: images in [0, 1], (B, 1, 50, 150) -> unclipped action (B, 2). `latent(x)`
gives act3's output, act2's without fc2 (trained to follow the teacher's 64-d latent). The
polynomials' coefficients (`coeffs`), intervals (`interval`) and observed input ranges
(`observed`) are in each PolyActivation's state (see `models.poly`); `spec()` lists everything
an exporter needs.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from torch import nn

from ciphernav.models.poly import PolyActivation, odd_tanh, poly_modules, quadratic_relu
from ciphernav.models.teacher import INPUT_SHAPE, conv_output_shape

CKKS_SLOTS_2_14 = 8192


class FHEStudent(nn.Module):
    def __init__(
        self,
        filters: int = 20,
        kernel: int = 8,
        stride: int = 4,
        hidden: int = 64,
        latent: int | None = None,
        action_dim: int = 2,
        conv_radius: float = 4.0,
        hidden_radius: float = 4.0,
        latent_radius: float = 2.0,
        latent_degree: int = 3,
        slots: int = CKKS_SLOTS_2_14,
        input_shape: Sequence[int] = INPUT_SHAPE,
        fc2: bool = True,
    ) -> None:
        super().__init__()
        latent = (64 if fc2 else hidden) if latent is None else latent
        if not fc2 and hidden != latent:
            raise ValueError(f"without fc2 the latent is act2's output: hidden ({hidden}) must "
                             f"equal latent ({latent})")
        self.arch: dict[str, Any] = {
            "filters": int(filters), "kernel": int(kernel), "stride": int(stride),
            "hidden": int(hidden), "latent": int(latent), "action_dim": int(action_dim),
            "conv_radius": float(conv_radius), "hidden_radius": float(hidden_radius),
            "latent_radius": float(latent_radius), "latent_degree": int(latent_degree),
            "slots": int(slots), "input_shape": [int(v) for v in input_shape],
            "fc2": bool(fc2),
        }
        c, h, w = conv_output_shape(input_shape, ((filters, kernel, stride),))
        self.conv_shape = (c, h, w)
        self.n_flatten = c * h * w
        if self.n_flatten > slots:
            raise ValueError(f"the flattened convolution output ({c}x{h}x{w} = {self.n_flatten}) "
                             f"does not fit {slots} slots: use fewer filters or a larger stride")
        self.conv = nn.Conv2d(int(input_shape[0]), filters, kernel, stride)
        self.bn1 = nn.BatchNorm2d(filters)
        self.act1 = quadratic_relu(conv_radius)
        self.flatten = nn.Flatten()
        self.fc1 = nn.Linear(self.n_flatten, hidden)
        self.bn2 = nn.BatchNorm1d(hidden)
        self.act2 = quadratic_relu(hidden_radius)
        if fc2:
            self.fc2 = nn.Linear(hidden, latent)
            self.act3 = odd_tanh(latent_degree, latent_radius)
        self.head = nn.Linear(latent, action_dim)

    @property
    def latent_dim(self) -> int:
        return self.arch["latent"]

    def layers(self) -> list[tuple[str, nn.Module]]:
        """The server's computation in order (name, module)."""
        names: tuple[str, ...] = ("conv", "bn1", "act1", "flatten", "fc1", "bn2", "act2")
        names += ("fc2", "act3", "head") if self.arch["fc2"] else ("head",)
        return [(n, getattr(self, n)) for n in names]

    def latent(self, x: torch.Tensor) -> torch.Tensor:
        y = self.act1(self.bn1(self.conv(x)))
        y = self.act2(self.bn2(self.fc1(self.flatten(y))))
        return self.act3(self.fc2(y)) if self.arch["fc2"] else y

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.latent(x))

    def depth(self) -> int:
        """Multiplicative depth of the whole network (BatchNorm folded)."""
        d = 0
        for _, m in self.layers():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                d += 1
            elif isinstance(m, PolyActivation):
                d += m.depth
        return d

    def spec(self) -> dict[str, Any]:
        """Shapes, depth and every polynomial (coefficients, interval, observed range)."""
        return {
            "arch": self.arch, "conv_output": list(self.conv_shape),
            "flattened": self.n_flatten, "depth": self.depth(),
            "layers": [n for n, _ in self.layers()],
            "activations": {n: m.spec() for n, m in poly_modules(self)},
        }
