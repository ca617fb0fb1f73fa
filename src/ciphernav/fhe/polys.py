"""Polynomial approximations used by the CKKS runtime (pure numpy, no ciphertexts).

Everything the encrypted run evaluates is a polynomial in a normalised variable t in [-1, 1],
kept in the Chebyshev basis (numerically stable at any degree). This module builds them:

- the paper's degree-7 odd tanh polynomial on [-2, 2] (its Fig. "rel_err");
- Cheon, Kim, Kim and Lee, "Efficient homomorphic comparison methods with optimal complexity"
  (Asiacrypt 2020, ePrint 2019/1234): f_n(x) = sum_{i=0..n} 4^-i C(2i, i) x (1 - x^2)^i and the
  fitted g_n, whose compositions g^dg o f^df approximate sign(x) on [-1, -eps] U [eps, 1];
- a data-driven choice of that composition for ReLU(x) = x (1 + sign(x / s)) / 2;
- Chebyshev interpolation of any function on [a, b].

Depth of a degree-d polynomial evaluated by `kernels.activations`: ceil(log2(d + 1)).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from itertools import combinations_with_replacement
from math import ceil, comb, log2

import numpy as np

P = np.polynomial.polynomial
C = np.polynomial.chebyshev

#: a polynomial's coefficients, lowest degree first: a list or a 1-D array
Coeffs = Sequence[float] | np.ndarray

#: The paper's tanh approximation on [-2, 2], power basis, lowest degree first.
TANH_PAPER: tuple[float, ...] = (
    0.0, 0.987653369, 0.0, -0.279044879, 0.0, 0.0605757714, 0.0, -0.00564857110,
)
TANH_PAPER_INTERVAL: tuple[float, float] = (-2.0, 2.0)

_G = {
    1: (0, 2126, 0, -1359),
    2: (0, 3334, 0, -6108, 0, 3796),
    3: (0, 4589, 0, -16577, 0, 25614, 0, -12860),
    4: (0, 5850, 0, -34974, 0, 97015, 0, -113492, 0, 46623),
}


def depth_of_degree(degree: int) -> int:
    """Multiplicative depth of a degree-`degree` polynomial at optimal evaluation."""
    return 0 if degree <= 0 else ceil(log2(degree + 1))


def cheon_f(n: int) -> np.ndarray:
    """Cheon et al. f_n (power basis): sum_{i<=n} 4^-i C(2i,i) x (1-x^2)^i, degree 2n+1."""
    out = np.zeros(2 * n + 2)
    for i in range(n + 1):
        term = P.polymul([0.0, 1.0], P.polypow([1.0, 0.0, -1.0], i)) * comb(2 * i, i) / 4**i
        out[: len(term)] += term
    return out


def cheon_g(n: int) -> np.ndarray:
    """Cheon et al. g_n (power basis, coefficients / 2^10 as published), degree 2n+1."""
    if n not in _G:
        raise ValueError(f"g_n is published for n in 1..4, got {n}")
    return np.asarray(_G[n], dtype=float) / 1024.0


def eval_power(coeffs: Coeffs, x: np.ndarray) -> np.ndarray:
    """Evaluate a power-basis polynomial (lowest degree first)."""
    return P.polyval(x, np.asarray(coeffs, dtype=float))


def compose_sign(stages: Sequence[Coeffs], t: np.ndarray) -> np.ndarray:
    """The composite sign approximation P_k(...P_1(t)) of power-basis stages."""
    y = np.asarray(t, dtype=float)
    for stage in stages:
        y = eval_power(stage, y)
    return y


def relu_by_comparator(x: np.ndarray, scale: float,
                       stages: Sequence[Coeffs]) -> np.ndarray:
    """ReLU(x) ~ x (1 + sign(x / scale)) / 2 with the composite sign approximation."""
    x = np.asarray(x, dtype=float)
    return x * (1.0 + compose_sign(stages, x / scale)) / 2.0


def stages_depth(stages: Sequence[Coeffs]) -> int:
    """Depth of the composite comparator (sum of the stages' depths)."""
    return sum(depth_of_degree(len(s) - 1) for s in stages)


@dataclass(frozen=True)
class ComparatorChoice:
    """A comparator composition picked from calibration data."""

    stages: list[list[float]]
    name: str
    depth: int
    mae: float
    max_error: float


def _stage_pool() -> dict[str, np.ndarray]:
    pool = {f"g{n}": cheon_g(n) for n in range(1, 5)}
    pool.update({f"f{n}": cheon_f(n) for n in range(1, 5)})
    return pool


def _candidates(max_depth: int) -> dict[int, list[tuple[str, list[np.ndarray]]]]:
    """Compositions g_a o ... o g_b o f_c o ... (g stages first, each kind in increasing n)
    by depth: up to 4 g stages (they widen the region away from 0) and 1-3 f stages."""
    pool = _stage_pool()
    gs = [k for k in pool if k[0] == "g"]
    fs = [k for k in pool if k[0] == "f"]
    out: dict[int, list[tuple[str, list[np.ndarray]]]] = {}
    for ng in range(5):
        for nf in range(1, 4):
            for g_seq in combinations_with_replacement(gs, ng):
                for f_seq in combinations_with_replacement(fs, nf):
                    names = list(g_seq) + list(f_seq)
                    stages = [pool[k] for k in names]
                    depth = stages_depth(stages)
                    if depth <= max_depth:
                        out.setdefault(depth, []).append((" ".join(names), stages))
    return out


def choose_comparator(samples: np.ndarray, scale: float, target_mae: float = 0.005,
                      max_depth: int = 20, units: np.ndarray | None = None
                      ) -> ComparatorChoice:
    """The shallowest Cheon composition whose ReLU error on `samples` has MAE <= target_mae.

    `samples` are pre-activation values seen on calibration data, `scale` the s of
    ReLU(x) = x * (1 + sign(x / s)) / 2 (the largest |x| seen times a margin). `units`, when
    given, holds each sample's factor back to the network's own units (its channel's scale,
    `export.equalize`): the errors, and so the MAE and max error, are counted in those units.
    Stages of different n may be mixed (g_3 o g_3 o g_1 o f_3, ...): such a mix often reaches
    the target one level below the uniform compositions of Cheon et al. Among compositions of
    equal depth the one with the smallest MAE wins. Raises ValueError when none within
    `max_depth` reaches the target.
    """
    x = np.asarray(samples, dtype=float).ravel()
    factor = 1.0 if units is None else np.asarray(units, dtype=float).ravel()
    exact = np.maximum(x, 0.0)
    for depth, cands in sorted(_candidates(max_depth).items()):
        best: ComparatorChoice | None = None
        for name, stages in cands:
            err = np.abs(relu_by_comparator(x, scale, stages) - exact) * factor
            mae = float(err.mean())
            if mae <= target_mae and (best is None or mae < best.mae):
                best = ComparatorChoice([list(map(float, s)) for s in stages], name, depth, mae,
                                        float(err.max()))
        if best is not None:
            return best
    raise ValueError(f"no comparator of depth <= {max_depth} reaches ReLU MAE {target_mae}")


def fit_chebyshev(fn: Callable[[np.ndarray], np.ndarray], a: float, b: float,
                  degree: int) -> tuple[np.ndarray, float]:
    """Chebyshev interpolant of `fn` on [a, b] (coefficients in t = (2x - a - b) / (b - a)).

    Returns the coefficients and the max error on 4001 points of [a, b].
    """
    # numpy's stub types the function as scalar -> scalar; chebinterpolate calls it once on
    # the array of Chebyshev nodes, as `fn` expects
    coeffs = C.chebinterpolate(lambda t: fn((t * (b - a) + a + b) / 2.0),  # type: ignore[type-var]
                               degree)
    x = np.linspace(a, b, 4001)
    err = float(np.abs(C.chebval((2 * x - a - b) / (b - a), coeffs) - fn(x)).max())
    return coeffs, err


def power_to_unit_chebyshev(coeffs: Coeffs, a: float, b: float) -> np.ndarray:
    """Chebyshev coefficients in t in [-1, 1] of p(u), u = ((b - a) t + a + b) / 2."""
    half, mid = (b - a) / 2.0, (a + b) / 2.0
    q = np.zeros(1)
    for c in reversed(np.asarray(coeffs, dtype=float)):
        q = P.polyadd(P.polymul(q, [mid, half]), [c])
    return C.poly2cheb(q)


def trim(coeffs: np.ndarray, tol: float = 1e-14) -> np.ndarray:
    """Drop negligible trailing coefficients (keeps at least one)."""
    c = np.asarray(coeffs, dtype=float)
    scale = max(float(np.abs(c).max()), 1.0)
    n = len(c)
    while n > 1 and abs(c[n - 1]) <= tol * scale:
        n -= 1
    return c[:n].copy()
