"""Polynomial activations that CKKS can evaluate, trained in place.

`PolyActivation` evaluates p(x) = sum_i coeffs[i] x^i (power basis, lowest degree first) and
states the interval [lo, hi] on which its input is meant to stay. What an exporter reads:

- `coeffs`: the coefficients (an nn.Parameter when learnable, else a buffer), power basis of x;
- `interval`: buffer (2,), the stated input interval [lo, hi];
- `observed`: buffer (2,), the smallest and largest input seen in training mode or while
  `track` is set (a calibration pass in eval mode);
- `degree`, `odd` and `depth` (multiplicative depth of the polynomial, folding the leading
  scale into the neighbouring layers): plain attributes, also in `spec()`.

In training mode each call stores `last_penalty`, the mean squared distance of its inputs
outside the interval; `range_penalty(model)` sums those over a model so a training loss can keep
every activation's input inside its interval. `fraction_outside` counts, per call, the share of
inputs outside the interval (in any mode) into `outside_count` / `seen_count` buffers.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

#: The paper's degree-7 odd tanh polynomial on [-2, 2] (power basis, lowest degree first).
TANH7_PAPER: tuple[float, ...] = (
    0.0, 0.987653369, 0.0, -0.279044879, 0.0, 0.0605757714, 0.0, -0.00564857110,
)
TANH7_INTERVAL: tuple[float, float] = (-2.0, 2.0)


def lstsq_poly(fn, degree: int, lo: float, hi: float, odd: bool = False,
               points: int = 2001) -> list[float]:
    """Least-squares power-basis fit of `fn` on [lo, hi]; odd powers only when `odd`."""
    x = torch.linspace(lo, hi, points, dtype=torch.float64)
    powers = [i for i in range(degree + 1) if not odd or i % 2 == 1]
    a = torch.stack([x**i for i in powers], dim=1)
    sol = torch.linalg.lstsq(a, fn(x).unsqueeze(1)).solution.squeeze(1)
    out = [0.0] * (degree + 1)
    for i, c in zip(powers, sol.tolist()):
        out[i] = float(c)
    return out


class PolyActivation(nn.Module):
    """p(x) = sum_i coeffs[i] x^i with a stated input interval; see the module docstring."""

    # parameters and buffers, declared for the type checker (nn.Module's attribute lookup
    # types them as Tensor | Module)
    coeffs: torch.Tensor
    interval: torch.Tensor
    observed: torch.Tensor
    outside_count: torch.Tensor
    seen_count: torch.Tensor
    odd_mask: torch.Tensor

    def __init__(
        self,
        coeffs: Sequence[float],
        interval: Sequence[float],
        learnable: bool = True,
        odd: bool = False,
        name: str = "poly",
    ) -> None:
        super().__init__()
        c = torch.tensor([float(v) for v in coeffs], dtype=torch.float32)
        if c.numel() < 2:
            raise ValueError("a polynomial activation needs degree >= 1")
        lo, hi = (float(v) for v in interval)
        if not lo < hi:
            raise ValueError(f"interval must have lo < hi, got {lo, hi}")
        self.odd = bool(odd)
        self.learnable = bool(learnable)
        self.kind = str(name)
        if self.odd:
            c[0::2] = 0.0
        if learnable:
            self.coeffs = nn.Parameter(c)
        else:
            self.register_buffer("coeffs", c)
        self.register_buffer("interval", torch.tensor([lo, hi]))
        self.register_buffer("observed", torch.tensor([math.inf, -math.inf]))
        self.register_buffer("outside_count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("seen_count", torch.zeros((), dtype=torch.float64))
        self.register_buffer("odd_mask", (torch.arange(c.numel()) % 2 == 1).float()
                             if self.odd else torch.ones(c.numel()))
        self.last_penalty: torch.Tensor | None = None
        self.track = False  # also update `observed` in eval mode (calibration passes)

    @property
    def degree(self) -> int:
        return int(self.coeffs.numel() - 1)

    @property
    def depth(self) -> int:
        """Multiplicative depth: ceil(log2(degree)) with the leading scale folded (x^2 -> 1)."""
        return max(1, math.ceil(math.log2(self.degree))) if self.degree > 1 else 0

    def effective_coeffs(self) -> torch.Tensor:
        return self.coeffs * self.odd_mask

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lo, hi = self.interval[0], self.interval[1]
        with torch.no_grad():
            outside = ((x < lo) | (x > hi)).sum().double()
            self.outside_count += outside
            self.seen_count += x.numel()
            if self.training or self.track:
                self.observed[0] = torch.minimum(self.observed[0], x.min())
                self.observed[1] = torch.maximum(self.observed[1], x.max())
        if self.training:
            self.last_penalty = (torch.relu(x - hi) ** 2 + torch.relu(lo - x) ** 2).mean()
        c = self.effective_coeffs()
        y = torch.zeros_like(x) + c[-1]
        for k in range(c.numel() - 2, -1, -1):  # Horner
            y = y * x + c[k]
        return y

    def reset_counts(self, observed: bool = False) -> None:
        self.outside_count.zero_()
        self.seen_count.zero_()
        if observed:
            self.observed.copy_(torch.tensor([math.inf, -math.inf]))

    def fraction_outside(self) -> float:
        return float(self.outside_count / self.seen_count) if self.seen_count > 0 else 0.0

    def spec(self) -> dict:
        """What an exporter needs: coefficients (power basis of x), interval, degree, depth."""
        return {
            "kind": self.kind,
            "coeffs": [float(v) for v in self.effective_coeffs().detach().tolist()],
            "interval": [float(v) for v in self.interval.tolist()],
            "observed": [float(v) for v in self.observed.tolist()],
            "degree": self.degree,
            "odd": self.odd,
            "depth": self.depth,
            "fraction_outside": self.fraction_outside(),
        }

    def extra_repr(self) -> str:
        lo, hi = self.interval.tolist()
        return f"{self.kind}, degree={self.degree}, interval=[{lo:g}, {hi:g}]"


def quadratic_relu(radius: float = 4.0, learnable: bool = True) -> PolyActivation:
    """a x^2 + b x + c, initialised to the least-squares fit of ReLU on [-radius, radius]."""
    coeffs = lstsq_poly(torch.relu, 2, -radius, radius)
    return PolyActivation(coeffs, (-radius, radius), learnable, odd=False, name="quad")


def odd_tanh(degree: int = 3, radius: float = 2.0, learnable: bool = True) -> PolyActivation:
    """An odd polynomial of `degree`, initialised to the least-squares fit of tanh."""
    if degree % 2 == 0:
        raise ValueError(f"an odd polynomial needs an odd degree, got {degree}")
    coeffs = lstsq_poly(torch.tanh, degree, -radius, radius, odd=True)
    return PolyActivation(coeffs, (-radius, radius), learnable, odd=True, name=f"odd{degree}")


def paper_tanh7() -> PolyActivation:
    """The paper's fixed degree-7 tanh polynomial on [-2, 2]."""
    return PolyActivation(TANH7_PAPER, TANH7_INTERVAL, learnable=False, odd=True, name="tanh7")


def poly_modules(model: nn.Module) -> list[tuple[str, PolyActivation]]:
    return [(n, m) for n, m in model.named_modules() if isinstance(m, PolyActivation)]


def range_penalty(model: nn.Module) -> torch.Tensor:
    """Sum of the `last_penalty` of every PolyActivation in `model` (call after a forward)."""
    terms = [m.last_penalty for _, m in poly_modules(model) if m.last_penalty is not None]
    if not terms:
        return torch.zeros(())
    return torch.stack(terms).sum()
