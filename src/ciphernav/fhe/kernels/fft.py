"""The Cooley-Tukey factorisation of the DFT: the plaintext side of the paper's HFT convolution.

The paper's eq. `dft`, H[u] = sum_v h[v] e^{-j 2 pi uv / N}, as log2 N radix-2
decimation-in-frequency stages S_1..S_L (Cooley & Tukey 1965; Cheon, Han & Hhan, "Faster
homomorphic DFT", IEEE Access 2019, the paper's [8701685]), each with 3 diagonals (offsets 0,
+h, -h). Consecutive stages are multiplied into one sparse matrix per group (`forward_factors`;
evaluated, one level per group; a group of r stages has at most 2^(r+1) - 1 diagonals). The
forward output comes in bit-reversed order, which is harmless: the spectrum is only multiplied
slot-wise and transformed back by the matching decimation-in-time inverse (`inverse_factors`).
Pure numpy; `kernels.hft_plan` turns these matrices into plaintext diagonals.
"""

from __future__ import annotations

import numpy as np


def bitrev(n: int) -> np.ndarray:
    """The bit-reversal permutation of 0..n-1 (n a power of two)."""
    bits = n.bit_length() - 1
    idx = np.arange(n)
    out = np.zeros(n, np.int64)
    for b in range(bits):
        out |= ((idx >> b) & 1) << (bits - 1 - b)
    return out


def dif_stages(n: int) -> list[np.ndarray]:
    """Cooley-Tukey radix-2 decimation-in-frequency stages S_1..S_L, L = log2 n.

    Stage with half-span h (n/2, n/4, ..., 1): in every block of 2h, a' = a + c and
    c' = (a - c) w_{2h}^t, w_m = e^{-j 2 pi / m}: 3 diagonals (0, +h, -h). Their product
    S_L ... S_1 is the DFT matrix of the paper's eq. `dft` with its rows in bit-reversed order:
    (S_L ... S_1 x)[k] = X[bitrev(k)].
    """
    if n < 1 or n & (n - 1):
        raise ValueError(f"DFT size {n} is not a power of two")
    mats = []
    h = n // 2
    while h >= 1:
        m = np.zeros((n, n), complex)
        for b in range(0, n, 2 * h):
            t = np.arange(h)
            w = np.exp(-2j * np.pi * t / (2 * h))
            m[b + t, b + t] = 1
            m[b + t, b + t + h] = 1
            m[b + t + h, b + t] = w
            m[b + t + h, b + t + h] = -w
        mats.append(m)
        h //= 2
    return mats


def _groups(mats: list[np.ndarray], levels: int) -> list[np.ndarray]:
    """Consecutive stages multiplied into `levels` matrices (first applied first)."""
    if not mats:
        return []
    levels = max(1, min(levels, len(mats)))
    bounds = np.linspace(0, len(mats), levels + 1).round().astype(int)
    out = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        g = np.eye(mats[0].shape[0], dtype=complex)
        for m in mats[a:b]:
            g = m @ g
        out.append(g)
    return out


def forward_factors(n: int, levels: int) -> list[np.ndarray]:
    """F (unnormalised, the paper's eq. `dft`) in bit-reversed output order, `levels` factors.

    The 1/n lives in the inverse: CKKS noise is absolute, so the signal is kept large where
    the noise enters; with F/n forward and F^H back the forward noise came out sqrt(n) times
    larger per slot, with F forward and F^H/n back it comes out sqrt(n) times smaller.
    """
    return _groups(dif_stages(n), levels)


def inverse_factors(n: int, levels: int) -> list[np.ndarray]:
    """F^-1 = F^H / n from bit-reversed input to natural output: S_1^H ... S_L^H (DIT) with
    each stage scaled by 1/2, grouped."""
    return _groups([m.conj().T / 2 for m in reversed(dif_stages(n))], levels)


def diagonals(m: np.ndarray, tol: float = 1e-13) -> dict[int, np.ndarray]:
    """Non-zero generalised diagonals: (M z)[r] = sum_d D_d[r] z[(r + d) mod n]."""
    n = m.shape[0]
    r = np.arange(n)
    out = {}
    for d in range(n):
        v = m[r, (r + d) % n]
        if np.any(np.abs(v) > tol):
            out[d] = v
    return out


def needed_inputs(mats: list[np.ndarray], need: set[int] | None) -> list[set[int] | None]:
    """For each factor (applied in order), which of its outputs are needed (None: all)."""
    out: list[set[int] | None] = [None] * len(mats)
    cur = need
    for k in range(len(mats) - 1, -1, -1):
        out[k] = cur
        rows = range(mats[k].shape[0]) if cur is None else sorted(cur)
        cur = {int(v) for u in rows for v in np.flatnonzero(np.abs(mats[k][u]) > 1e-13)}
    return out


def matrix_coeffs(m: np.ndarray) -> dict[tuple[int, int], complex]:
    """The non-zero entries of `m`: {(row, column): value}."""
    u, v = np.nonzero(np.abs(m) > 1e-13)
    return {(int(a), int(b)): complex(m[a, b]) for a, b in zip(u, v)}
