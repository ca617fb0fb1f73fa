"""The paper's convolution: homomorphic Fourier transform (HFT) on row-wise ciphertexts.

Layout (paper, "Input Adaptations for FHE"): image row r of an H x W frame is one ciphertext,
zero-padded to N slots (a power of two, 256 for the 50 x 150 frames) and replicated with period
N over the ring's slots (`packing.rowwise_layout`). The paper's convolution (its eq.
`convolution`, y = G^-1{H(u) F(u)}, with the DFT of its eq. `dft`, H[u] = sum_v h[v] e^{-j 2 pi
uv / N}) is evaluated in five steps:

(i)   HFT of every row: the N-point DFT as Cooley-Tukey's factorisation (Cooley & Tukey 1965;
      Cheon, Han & Hhan, "Faster homomorphic DFT", IEEE Access 2019, the paper's [8701685]) into
      log2 N radix-2 decimation-in-frequency stages S_1..S_L, each with 3 diagonals (offsets 0,
      +h, -h); `row_levels` consecutive groups of stages are multiplied into one sparse matrix
      each (one level per group; a group of r stages has at most 2^(r+1) - 1 diagonals). The
      output comes in bit-reversed order, which is harmless: the spectrum is only multiplied
      slot-wise and transformed back by the matching decimation-in-time inverse.
(ii)  transpose across row ciphertexts, (iii) row HFT of the transpose, (iv) transpose back:
      together they are the H-point DFT along the columns. `transpose` implements (ii)/(iv)
      with masks and rotations (the paper's [zekri_transpose] step); the convolution itself
      evaluates (ii)-(iv) as the same Cooley-Tukey stages applied *across* the row ciphertexts
      (Y_u = sum_v C[u, v] X_v with scalar twiddles): identical result, no rotation at all,
      where two transposes would cost rows * cols masked products each (see `transpose`).
(v)   product with the filter's spectrum (zero-padded filter, FFT in plaintext, one per output
      channel, all reusing the input's transform) and the inverse transform; then the strided
      extraction: rotate left by (N - p) % N (and rows down by p: a renumbering of ciphertexts),
      multiply by a 0/1 mask keeping slots j*s, j < W_out.

Complex slots: OpenFHE 1.6.1's Python binding encodes complex vectors only in a context made
with CCParamsCKKSRNS.SetCKKSDataType(COMPLEX); `backend.Context` makes REAL contexts (imaginary
parts are dropped). So every complex vector is carried as two real ciphertexts (re, im); a
complex plaintext diagonal costs 4 real products (2 on a real input) and every rotation is
paid twice (once when the input is real).

Linear vs circular: the circular correlation c = G^-1{X conj(W)} equals the zero-padded linear
one on every sample the output reads when N >= W + p along the rows (and N_h >= H + p along the
columns); the full linear convolution (length W + k - 1) would need N >= W + k - 1 (157 <= 256
for the paper's frames). Output channels are batched in the N-slot blocks of the free slots:
block o of an output row ciphertext holds channel o, so the inverse transform runs once per
output row for slots // N channels (rotations there are block-cyclic: two rotations per
diagonal, the split folded into the diagonals' masks).

Depth (fold=True, the default): 2 * (row_levels + col_levels): the filter product is folded
into the first inverse column group, the extraction shift into the filter's phase, the mask into
the last inverse row group. fold=False follows the paper literally: + 1 level for the product,
+ 1 for the rotate-and-mask extraction.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.packing import (
    Layout,
    bsgs_split,
    channel_block_layout,
    next_pow2,
    pack,
    rowwise_slots_layout,
    signed,
    unpack,
)

_STAGE_IDS = itertools.count()

#: a complex vector as two real ciphertexts (re, im); im None when the vector is real
CT = tuple[Any, Any]


# -- plaintext side: Cooley-Tukey factors ------------------------------------------------------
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


@dataclass
class RowStage:
    """One level of a transform inside ciphertexts: out = sum_(r, P) P * rot(z, r).

    With `bsgs` (baby-step giant-step, Halevi-Shoup), r = g + b with b = r mod n1 and
    out = sum_g rot(sum_b roll(P, g) * rot(z, b), g): |baby| hoisted rotations per input part
    and |giant| rotations per output part instead of one per term.
    """

    terms: list[tuple[int, np.ndarray]]
    real_only: bool = False
    n1: int = 0
    #: giant step g -> [(baby step b, plaintext rolled by g)]
    giants: dict[int, list[tuple[int, np.ndarray]]] = field(default_factory=dict)
    #: cache key of this stage's encoded diagonals (unique per stage built in this process)
    uid: int = field(default_factory=lambda: next(_STAGE_IDS))

    def rotations(self) -> set[int]:
        """Rotation amounts (0 excluded)."""
        if not self.giants:
            return {r for r, _ in self.terms if r}
        rots = {b for lst in self.giants.values() for b, _ in lst} | set(self.giants)
        return {r for r in rots if r}


def _bsgs(stage: RowStage, slots: int) -> RowStage:
    split = bsgs_split(np.array([r for r, _ in stage.terms]), slots, 2)
    giants: dict[int, list[tuple[int, np.ndarray]]] = {}
    for r, p in stage.terms:
        b = int(np.mod(r, split.n1))
        g = int(signed(r - b, slots))
        giants.setdefault(g, []).append((b, np.roll(p, g)))
    return RowStage(stage.terms, stage.real_only, split.n1, giants)


def row_stage(m: np.ndarray, slots: int, blocks_differ: bool, out_mask: np.ndarray | None = None,
              real_only: bool = False, bsgs: bool = True) -> RowStage:
    """Plaintext diagonals of n x n matrix `m` applied to every n-slot block of a ciphertext.

    Replicated input (every block equal, period n): rotation d per diagonal. Blocks that differ
    (channel-batched): block-cyclic rotation, rot(z, d) on slots r < n - d of each block and
    rot(z, d - n) on the others, the split folded into two masked plaintexts (2 rotations per
    diagonal). `out_mask` (slots) multiplies every plaintext (a mask folded in, no level).
    """
    n = m.shape[0]
    reps = slots // n
    pos = np.tile(np.arange(n), reps)
    terms: list[tuple[int, np.ndarray]] = []
    for d, v in diagonals(m).items():
        p = np.tile(v, reps)
        if out_mask is not None:
            p = p * out_mask
        if d == 0 or not blocks_differ:
            parts = [(d, p)]
        else:
            parts = [(d, np.where(pos < n - d, p, 0)), (d - n, np.where(pos >= n - d, p, 0))]
        terms += [(int(signed(r, slots)), q) for r, q in parts if np.any(q != 0)]
    stage = RowStage(terms, real_only)
    return _bsgs(stage, slots) if bsgs else stage


# -- encrypted side ------------------------------------------------------------------------------
def _nz(v: np.ndarray | complex) -> bool:
    return bool(np.any(np.abs(v) > 1e-15))


def _mul_real(ctx: Context, ct: Any, a: np.ndarray | float, key: Any = None) -> Any:
    """ct * a for a real scalar or slot vector; +-1 scalars cost nothing. A vector with a `key`
    is encoded once and kept in ctx (the same diagonals serve every row and frame)."""
    if np.ndim(a) == 0:
        a = float(a)
        if a == 1.0:
            return ct
        if a == -1.0:
            return ctx.negate(ct)
        return ctx.mult_scalar(ct, a)
    if key is not None:
        return ctx.mult_plain_cached(ct, np.asarray(a, float), key)
    return ctx.mult_plain(ct, np.asarray(a, float))


def _acc(ctx: Context, acc: Any, term: Any) -> Any:
    return term if acc is None else ctx.add(acc, term)


def cmul(ctx: Context, z: CT, c: np.ndarray | complex, real_only: bool = False,
         key: Any = None) -> CT:
    """(re + j im) (a + j b) = (a re - b im) + j (a im + b re), skipping zero or absent parts."""
    re, im = z
    a, b = np.real(c), np.imag(c)
    ka, kb, kn = ((key, "a"), (key, "b"), (key, "-b")) if key is not None else (None,) * 3
    na, nb = _nz(a), _nz(b)
    out_re = out_im = None
    if na and re is not None:
        out_re = _mul_real(ctx, re, a, ka)
    if nb and im is not None:
        out_re = _acc(ctx, out_re, _mul_real(ctx, im, -b, kn))
    if not real_only:
        if na and im is not None:
            out_im = _mul_real(ctx, im, a, ka)
        if nb and re is not None:
            out_im = _acc(ctx, out_im, _mul_real(ctx, re, b, kb))
    return out_re, out_im


def _rescaled(ctx: Context, z: CT, on: bool = True) -> CT:
    """Both parts with their pending (lazy FLEXIBLEAUTO) rescale done once, not in every
    product of a rotated copy (`Context.rescale`). Faster, but the rotations' key-switching
    noise then lands at scale Delta instead of Delta^2 (about 2x the error measured here)."""
    if not on:
        return z
    return tuple(None if p is None else ctx.rescale(p) for p in z)  # type: ignore[return-value]


def cadd(ctx: Context, x: CT | None, y: CT) -> CT:
    """x + y on complex pairs (x None: y)."""
    if x is None:
        return y
    re = y[0] if x[0] is None else (x[0] if y[0] is None else ctx.add(x[0], y[0]))
    im = y[1] if x[1] is None else (x[1] if y[1] is None else ctx.add(x[1], y[1]))
    return re, im


def apply_row_stage(ctx: Context, z: CT, stage: RowStage, cache: bool = True,
                    rescale: bool = True) -> CT:
    """One level inside the ciphertexts: sum_(r, P) P * rot(z, r), rotations hoisted.

    Depth 1. Without BSGS: |{r != 0}| hoisted rotations per non-None part of z. With BSGS:
    |baby| - 1 hoisted per part plus |giant| - 1 per output part (1 part when real_only).
    Real products: 2 per term on a real z, 4 on a complex one (2 when real_only). With `cache`
    the diagonals are encoded once per level and kept in ctx (one plaintext each).
    """
    z = _rescaled(ctx, z, rescale)
    if not stage.giants:
        rs = sorted({r for r, _ in stage.terms})
        rot = [ctx.hoisted_rotations(part, rs) if part is not None else None for part in z]
        acc: CT | None = None
        for r, p in stage.terms:
            zr = tuple(None if q is None else q[r] for q in rot)
            key = ("conv_hft", stage.uid, r) if cache else None
            acc = cadd(ctx, acc, cmul(ctx, zr, p, stage.real_only, key))
        assert acc is not None
        return acc
    babies = sorted({b for lst in stage.giants.values() for b, _ in lst})
    rot = [ctx.hoisted_rotations(part, babies) if part is not None else None for part in z]
    out: CT | None = None
    for g in sorted(stage.giants):
        inner: CT | None = None
        for b, p in stage.giants[g]:
            zb = tuple(None if q is None else q[b] for q in rot)
            key = ("conv_hft", stage.uid, g, b) if cache else None
            inner = cadd(ctx, inner, cmul(ctx, zb, p, stage.real_only, key))
        assert inner is not None
        inner = tuple(None if q is None else ctx.rotate(q, g) for q in inner)
        out = cadd(ctx, out, inner)
    assert out is not None
    return out


def row_transform(ctx: Context, z: CT, stages: list[RowStage], rescale: bool = True) -> CT:
    """Apply the row stages in order (depth len(stages))."""
    for st in stages:
        z = apply_row_stage(ctx, z, st, rescale=rescale)
    return z


def needed_inputs(mats: list[np.ndarray], need: set[int] | None) -> list[set[int] | None]:
    """For each factor (applied in order), which of its outputs are needed (None: all)."""
    out: list[set[int] | None] = [None] * len(mats)
    cur = need
    for k in range(len(mats) - 1, -1, -1):
        out[k] = cur
        rows = range(mats[k].shape[0]) if cur is None else sorted(cur)
        cur = {int(v) for u in rows for v in np.flatnonzero(np.abs(mats[k][u]) > 1e-13)}
    return out


def apply_column(ctx: Context, rows: list[CT | None], coeff: dict[tuple[int, int], Any],
                 n_out: int, need: set[int] | None = None, real_only: bool = False,
                 rescale: bool = True) -> list[CT | None]:
    """Across ciphertexts: Y_u = sum_v coeff[(u, v)] X_v (complex scalars or slot vectors).

    No rotation. Depth 1 (0 if every coefficient is +-1 or +-j... counted as 1). Real
    products: 4 per non-trivial coefficient on a complex X_v, 2 on a real one; None rows (zero
    padding) and outputs outside `need` cost nothing.
    """
    out: list[CT | None] = [None] * n_out
    rows = [None if z is None else _rescaled(ctx, z, rescale) for z in rows]
    by_u: dict[int, list[tuple[int, Any]]] = {}
    for (u, v), c in coeff.items():
        by_u.setdefault(u, []).append((v, c))
    for u, terms in by_u.items():
        if need is not None and u not in need:
            continue
        acc: CT | None = None
        for v, c in sorted(terms, key=lambda t: t[0]):
            if rows[v] is None or not _nz(c):
                continue
            acc = cadd(ctx, acc, cmul(ctx, rows[v], c, real_only))
        out[u] = acc
    return out


def _matrix_coeffs(m: np.ndarray) -> dict[tuple[int, int], complex]:
    u, v = np.nonzero(np.abs(m) > 1e-13)
    return {(int(a), int(b)): complex(m[a, b]) for a, b in zip(u, v)}


def column_transform(ctx: Context, rows: list[CT | None], mats: list[np.ndarray],
                     need: set[int] | None = None, rescale: bool = True) -> list[CT | None]:
    """The Cooley-Tukey factors `mats` applied across the row ciphertexts, pruned to `need`.

    Equals steps (ii)-(iv) of the paper (transpose, row HFT, transpose back). Depth len(mats).
    """
    needs = needed_inputs(mats, need)
    for m, nd in zip(mats, needs):
        rows = apply_column(ctx, rows, _matrix_coeffs(m), m.shape[0], nd, rescale=rescale)
    return rows


def transpose(ctx: Context, cts: list[Any], cols: int, period: int,
              rescale: bool = True) -> list[Any]:
    """The paper's step (ii): rows x cols matrix (row i in ciphertext i, slots 0..cols-1,
    period `period`) -> cols ciphertexts, column j in slots 0..rows-1 (same period).

    z_i = rot(ct_i, -i); w_j = sum_i e_{(i + j) mod P} * z_i (e_t: 1 at slots = t mod P);
    out_j = rot(w_j, j): then out_j[i] = z_i[i + j] = ct_i[j]. Needs rows, cols <= period.
    None rows are zero rows (skipped). Depth 1. Rotations: (rows - 1) + (cols - 1). Products:
    rows * cols (0/1 masks).
    """
    rows = len(cts)
    if rows > period or cols > period:
        raise ValueError(f"a {rows} x {cols} transpose does not fit period {period}")
    slots = ctx.slots
    z = [None if ct is None else ctx.rotate(ctx.rescale(ct) if rescale else ct, -i)
         for i, ct in enumerate(cts)]
    pos = np.arange(slots) % period
    out = []
    for j in range(cols):
        w = None
        for i in range(rows):
            if z[i] is not None:
                mask = (pos == (i + j) % period).astype(float)
                w = _acc(ctx, w, ctx.mult_plain_cached(z[i], mask, ("conv_hft.e", period,
                                                                     (i + j) % period)))
        out.append(None if w is None else ctx.rotate(w, j))
    return out


def column_by_transpose(ctx: Context, rows: list[CT | None], n: int,
                        stages: list[RowStage], rescale: bool = True) -> list[CT | None]:
    """The paper's steps (ii)-(iv) literally: transpose the N_h x N grid of complex rows
    (re and im each), N_h-point row HFT of the N transposed rows (block-cyclic in N_h-slot
    blocks), transpose back. Same result as `column_transform`.

    Depth 2 + len(stages). Rotations: 2 * 2 * (N_h + N - 2) for the transposes plus the
    stages' per transposed row. Products: 2 * 2 * N_h * N masks plus the stages'.
    """
    nh = len(rows)
    parts = []
    for k in (0, 1):
        cts = [None if z is None else z[k] for z in rows]
        parts.append(transpose(ctx, cts, n, n, rescale) if any(c is not None for c in cts)
                     else [None] * n)
    cols = [row_transform(ctx, (re, im), stages, rescale) for re, im in zip(*parts)]
    back = [transpose(ctx, [z[k] for z in cols], nh, n, rescale) for k in (0, 1)]
    return list(zip(*back))


def transpose_rotations(rows: int, cols: int, slots: int) -> set[int]:
    """Rotation keys `transpose` needs."""
    return {int(signed(-i, slots)) for i in range(1, rows)} | {
        int(signed(j, slots)) for j in range(1, cols)}


def extract_strided(ctx: Context, z: Any, n: int, shift: int, stride: int, width: int,
                    blocks: int, rescale: bool = True) -> Any:
    """Paper's strided extraction on one real row ciphertext of channel blocks of n slots:
    rotate left by `shift` (block-cyclic) and keep slots j*stride, j < width, of `blocks` blocks.

    Depth 1. Rotations: 0 (shift 0), else 2 (block-cyclic split). Products: 1 or 2 masks.
    """
    slots = ctx.slots
    pos = np.arange(slots) % n
    blk = np.arange(slots) // n
    keep = ((pos % stride == 0) & (pos // stride < width) & (blk < blocks)).astype(float)
    shift %= n
    z = ctx.rescale(z) if rescale else z
    if shift == 0:
        return ctx.mult_plain(z, keep)
    lo = ctx.mult_plain(ctx.rotate(z, shift), np.where(pos < n - shift, keep, 0.0))
    hi = ctx.mult_plain(ctx.rotate(z, shift - n), np.where(pos >= n - shift, keep, 0.0))
    return ctx.add(lo, hi)


# -- the convolution --------------------------------------------------------------------------
@dataclass
class HFTPlan:
    """Everything the encrypted HFT convolution needs, built in numpy."""

    in_shape: tuple[int, int]
    n: int
    nh: int
    cout: int
    kernel: tuple[int, int]
    stride: tuple[int, int]
    padding: tuple[int, int]
    out_hw: tuple[int, int]
    slots: int
    fold: bool
    fwd_row: list[RowStage]
    fwd_col: list[np.ndarray]
    inv_col: list[np.ndarray]
    #: per channel group: (spectrum per spectrum row u (slots, complex), bias slot vector)
    groups: list[tuple[list[np.ndarray], np.ndarray]]
    inv_row: list[RowStage]
    out_rows: list[int]
    per_group: int
    depth: int
    notes: dict[str, Any] = field(default_factory=dict)
    #: column="transpose": the N_h-point row stages run on the transposed grid (paper (iii))
    col_stages: list[RowStage] = field(default_factory=list)
    #: rescale before rotating (faster; key-switching noise at scale Delta, see `_rescaled`)
    eager_rescale: bool = True

    def rotations(self) -> set[int]:
        """Rotation indices to generate keys for."""
        rots = set()
        for st in self.fwd_row + self.inv_row + self.col_stages:
            rots |= st.rotations()
        if self.col_stages:
            rots |= transpose_rotations(self.n, self.n, self.slots)
        if not self.fold:
            shift = (self.n - self.padding[1]) % self.n
            if shift:
                rots |= {int(signed(shift, self.slots)), int(signed(shift - self.n, self.slots))}
        return {r for r in rots if r % self.slots}

    def out_layout(self) -> tuple[int, int, int]:
        """(channels per ciphertext, block size n, stride): output (o, i, j) is in ciphertext
        [o // per_group][i], slot (o % per_group) * n + j * stride_w."""
        return self.per_group, self.n, self.stride[1]


def _first_layer(in_shape: tuple[int, int], weight: np.ndarray, stride: tuple[int, int],
                 padding: tuple[int, int], n: int | None
                 ) -> tuple[int, int, int, int, int, tuple[int, int], tuple[int, int], int]:
    """(H, W, C_out, k_h, k_w, stride, padding, N) of a first layer in the row-wise layout,
    N the row period (default: the power of two >= W + p_w, at least 4)."""
    h, w = in_shape
    cout, cin, kh, kw = weight.shape
    if cin != 1:
        raise ValueError("the row-wise kernels take the first layer's single input channel, "
                         f"got {cin}")
    return h, w, cout, kh, kw, stride, padding, n or max(next_pow2(w + padding[1]), 4)


def plan_hft_conv(in_shape: tuple[int, int], weight: np.ndarray, bias: np.ndarray,
                  stride: tuple[int, int], padding: tuple[int, int], slots: int,
                  n: int | None = None, row_levels: int = 2, col_levels: int = 2,
                  fold: bool = True, column: str = "butterfly",
                  eager_rescale: bool = True) -> HFTPlan:
    """Plan y = conv2d(x, weight, bias, stride, padding) (cross-correlation, as torch) on a
    one-channel H x W input in the row-wise layout, by the paper's eq. `convolution`.

    Spectrum: c_o = G^-1{X conj(W_o)} (circular correlation, X and W_o 2-D DFTs on N_h x N);
    y[o, i, j] = c_o[i s_h - p_h, j s_w - p_w]. With fold, the shift by p is the phase
    e^{-j 2 pi (u p_h / N_h + v p_w / N)} on the filter's spectrum and the stride mask rides on
    the last inverse row stage.
    """
    h, w, cout, kh, kw, (sh, sw), (ph, pw), n = _first_layer(in_shape, weight, stride,
                                                              padding, n)
    nh = max(next_pow2(h + ph), 4)
    if n < w + pw or nh < h + ph or n > slots:
        raise ValueError(f"rows need {w + pw} <= N={n} <= {slots}, columns {h + ph} <= {nh}")
    ho, wo = (h + 2 * ph - kh) // sh + 1, (w + 2 * pw - kw) // sw + 1
    per_group = slots // n
    reps = slots // n
    br, brh = bitrev(n), bitrev(nh)
    fwd_row = [row_stage(m, slots, False) for m in forward_factors(n, row_levels)]
    fwd_col = forward_factors(nh, col_levels)
    inv_col = inverse_factors(nh, col_levels)
    pos = np.tile(np.arange(n), reps)
    blk = np.repeat(np.arange(reps), n)
    inv_mats = inverse_factors(n, row_levels)
    mask = None
    if fold:
        mask = ((pos % sw == 0) & (pos // sw < wo)).astype(float)
    inv_row = [row_stage(m, slots, True, mask if (k == len(inv_mats) - 1) else None,
                         real_only=k == len(inv_mats) - 1) for k, m in enumerate(inv_mats)]
    u = np.arange(nh)[:, None]
    v = np.arange(n)[None, :]
    phase = np.exp(-2j * np.pi * (u * ph / nh + v * pw / n)) if fold else 1.0
    groups = []
    for g0 in range(0, cout, per_group):
        chans = range(g0, min(cout, g0 + per_group))
        spec = np.zeros((nh, slots), complex)
        bvec = np.zeros(slots)
        for k, o in enumerate(chans):
            wpad = np.zeros((nh, n))
            wpad[:kh, :kw] = weight[o, 0]
            fo = np.conj(np.fft.fft2(wpad)) * phase  # conj: correlation, phase: shift by p
            spec[:, k * n:(k + 1) * n] = fo[brh][:, br]  # bit-reversed like the spectrum
            sel = (blk == k) & (pos % sw == 0) & (pos // sw < wo)
            bvec[sel] = bias[o]
        groups.append((list(spec), bvec))
    if fold:
        out_rows = [i * sh for i in range(ho)]
        depth = 2 * (len(fwd_row) + len(fwd_col))
    else:
        out_rows = [(i * sh - ph) % nh for i in range(ho)]
        depth = 2 * (len(fwd_row) + len(fwd_col)) + 2
    if column not in ("butterfly", "transpose"):
        raise ValueError(f"column must be butterfly or transpose, got {column!r}")
    col_stages = []
    if column == "transpose":
        if nh > n:
            raise ValueError(f"a transposed column of {nh} does not fit {n} slots")
        col_stages = [row_stage(m, slots, True) for m in forward_factors(nh, col_levels)]
        depth += 2
    return HFTPlan((h, w), n, nh, cout, (kh, kw), (sh, sw), (ph, pw), (ho, wo), slots, fold,
                   fwd_row, fwd_col, inv_col, groups, inv_row, out_rows, per_group, depth,
                   {"row_levels": len(fwd_row), "col_levels": len(fwd_col), "column": column,
                    "eager_rescale": eager_rescale}, col_stages, eager_rescale)


def spectrum(ctx: Context, plan: HFTPlan, rows: list[Any]) -> list[CT | None]:
    """Steps (i)-(iv): the 2-D transform of the H row ciphertexts (bit-reversed both ways,
    unnormalised). Shared by every output channel.

    Depth row_levels + col_levels (+ 2 with column="transpose", the paper's literal (ii)-(iv)).
    Rotations: per input row, the forward row stages' (BSGS) rotations, once for the real first
    group and twice (re, im) for each later group; none across ciphertexts (butterflies).
    """
    if len(rows) != plan.in_shape[0]:
        raise ValueError(f"expected {plan.in_shape[0]} row ciphertexts, got {len(rows)}")
    er = plan.eager_rescale
    spec = [row_transform(ctx, (r, None), plan.fwd_row, er) for r in rows]
    padded: list[CT | None] = list(spec) + [None] * (plan.nh - len(spec))
    if plan.col_stages:
        return column_by_transpose(ctx, padded, plan.n, plan.col_stages, er)
    return column_transform(ctx, padded, plan.fwd_col, rescale=er)


def apply_hft_conv(ctx: Context, plan: HFTPlan, rows: list[Any]) -> list[list[Any]]:
    """The HFT convolution on H row ciphertexts (period N, values in slots 0..W-1).

    Returns per channel group the H_out output row ciphertexts: output (o, i, j) at slot
    (o % per_group) * N + j * s_w of ciphertext [o // per_group][i] (zeros elsewhere).
    Depth `plan.depth`; rotations: the forward stages per input row (`spectrum`) plus, per
    channel group and output row, two per diagonal of each inverse row stage per part (re, im);
    the inverse column stages and the filter product rotate nothing.
    """
    spec = spectrum(ctx, plan, rows)
    return [apply_filters(ctx, plan, spec, g) for g in range(len(plan.groups))]


def apply_filters(ctx: Context, plan: HFTPlan, spec: list[CT | None], g: int) -> list[Any]:
    """Step (v) for channel group g: product with the filters' spectra (one DFT per channel,
    in the channel's slot block), inverse column and row transforms, strided extraction."""
    er = plan.eager_rescale
    filt, bias = plan.groups[g]
    need = set(plan.out_rows)
    inv = plan.inv_col
    needs = needed_inputs(inv, need)
    if plan.fold:  # the filter product rides on the first inverse column group
        m = inv[0]
        coeff = {(u, v): m[u, v] * filt[v] for (u, v) in _matrix_coeffs(m)}
        cur = apply_column(ctx, spec, coeff, m.shape[0], needs[0], rescale=er)
        rest = list(zip(inv[1:], needs[1:]))
    else:  # the paper: element-wise product, then the inverse transform
        cur = [None if z is None else cmul(ctx, z, filt[u]) for u, z in enumerate(spec)]
        rest = list(zip(inv, needs))
    for m, nd in rest:
        cur = apply_column(ctx, cur, _matrix_coeffs(m), m.shape[0], nd, rescale=er)
    nblocks = min(plan.per_group, plan.cout - g * plan.per_group)
    outs = []
    for r in plan.out_rows:
        z = cur[r]
        if z is None:
            raise ValueError(f"output row {r} has no contribution")
        y = row_transform(ctx, z, plan.inv_row, er)[0]
        if not plan.fold:
            y = extract_strided(ctx, y, plan.n, (plan.n - plan.padding[1]) % plan.n,
                                plan.stride[1], plan.out_hw[1], nblocks, er)
        outs.append(ctx.add_plain(y, bias) if np.any(bias) else y)
    return outs


def output_layout(plan: HFTPlan | SpatialPlan) -> Layout:
    """The output's `packing.Layout` (ciphertexts in `apply_hft_conv`'s order, flattened)."""
    return channel_block_layout((plan.cout, *plan.out_hw), plan.per_group * plan.n, plan.n,
                                plan.stride[1])


def decode_output(plan: HFTPlan | SpatialPlan, vecs: list[list[np.ndarray]]) -> np.ndarray:
    """(C_out, H_out, W_out) from decrypted output rows (`apply_hft_conv`'s layout)."""
    return unpack(output_layout(plan), [v for g in vecs for v in g])


def encode_rows(x: np.ndarray, n: int, slots: int) -> list[np.ndarray]:
    """Slot vectors of the row-wise layout: row r zero-padded to n, replicated over slots."""
    x = np.asarray(x, float)
    if x.ndim == 2:
        x = x[None]
    if x.shape[0] != 1:
        raise ValueError("one input channel expected")
    return pack(rowwise_slots_layout(x.shape, slots, n), x)


# -- the spatial baseline on the same layout ----------------------------------------------------
@dataclass
class SpatialPlan:
    """Direct per-tap convolution on row-wise ciphertexts, output as `apply_hft_conv`'s."""

    in_shape: tuple[int, int]
    n: int
    cout: int
    stride: tuple[int, int]
    padding: tuple[int, int]
    out_hw: tuple[int, int]
    per_group: int
    #: per group, per output row: [(input row, rotation, plaintext)]
    taps: list[list[list[tuple[int, int, np.ndarray]]]]
    bias: list[np.ndarray]
    depth: int = 1

    def rotations(self) -> set[int]:
        """Rotation indices to generate keys for."""
        return {r for g in self.taps for row in g for _, r, _ in row if r}


def plan_spatial_conv(in_shape: tuple[int, int], weight: np.ndarray, bias: np.ndarray,
                      stride: tuple[int, int], padding: tuple[int, int], slots: int,
                      n: int | None = None) -> SpatialPlan:
    """The spatial-domain method the paper's Table 1 prices at O(m^2 n^2) products:

    y[o, i, j] = b[o] + sum_{di, dj} w[o, di, dj] x[i s - p + di, j s - p + dj], evaluated per
    output row i as sum_{di, dj} P_{di, dj} * rot(x_{i s - p + di}, dj - p): one rotation
    (hoisted, shared by every output row and channel) and one plaintext product per kernel
    tap, P_{di, dj} holding w[o, di, dj] at slots (o % per_group) * N + j s (the stride mask
    folded in). Depth 1. Rotations: H * (k_w - 1) (those with dj != p). Products: per channel
    group, H_out * k_h * k_w (taps on padding rows skipped).
    """
    h, w, cout, kh, kw, (sh, sw), (ph, pw), n = _first_layer(in_shape, weight, stride,
                                                              padding, n)
    ho, wo = (h + 2 * ph - kh) // sh + 1, (w + 2 * pw - kw) // sw + 1
    per_group = slots // n
    pos = np.arange(slots) % n
    blk = np.arange(slots) // n
    strided = (pos % sw == 0) & (pos // sw < wo)
    taps, biases = [], []
    for g0 in range(0, cout, per_group):
        chans = list(range(g0, min(cout, g0 + per_group)))
        sel = [(blk == k) & strided for k in range(len(chans))]
        rows = []
        for i in range(ho):
            lst = []
            for di in range(kh):
                r = i * sh - ph + di
                if not 0 <= r < h:
                    continue
                for dj in range(kw):
                    p = np.zeros(slots)
                    for k, o in enumerate(chans):
                        p[sel[k]] = weight[o, 0, di, dj]
                    if np.any(p):
                        lst.append((r, int(signed(dj - pw, slots)), p))
            rows.append(lst)
        taps.append(rows)
        b = np.zeros(slots)
        for k, o in enumerate(chans):
            b[sel[k]] = bias[o]
        biases.append(b)
    return SpatialPlan((h, w), n, cout, (sh, sw), (ph, pw), (ho, wo), per_group, taps, biases)


def apply_spatial_conv(ctx: Context, plan: SpatialPlan, rows: list[Any]) -> list[list[Any]]:
    """Evaluate `plan_spatial_conv` on H row ciphertexts (layout of `apply_hft_conv`)."""
    need: dict[int, set[int]] = {}
    for g in plan.taps:
        for row in g:
            for r, rot, _ in row:
                need.setdefault(r, set()).add(rot)
    rot = {r: ctx.hoisted_rotations(rows[r], sorted(ks)) for r, ks in need.items()}
    outs = []
    for g, grp in enumerate(plan.taps):
        cts = []
        for row in grp:
            acc = None
            for r, k, p in row:
                acc = _acc(ctx, acc, ctx.mult_plain(rot[r][k], p))
            cts.append(ctx.add_plain(acc, plan.bias[g]))
        outs.append(cts)
    return outs


def run_first_conv(params: Any, weight: np.ndarray, bias: np.ndarray, stride: tuple[int, int],
                   padding: tuple[int, int], frames: np.ndarray, row_levels: int = 2,
                   col_levels: int = 2) -> dict[str, Any]:
    """Encrypt `frames` (N, 1, H, W) row-wise, convolve by HFT, decrypt, compare with numpy.

    This process plays client and server (it keys, encrypts and decrypts). `params` (a
    backend.CKKSParams) must hold `plan_hft_conv(...).depth` levels. Returns the figures:
    parameters, depth planned and used, rotation keys, per-frame seconds, key generation
    seconds, MAE and max abs error against `ops.conv2d.correlate` (same stride and padding).
    """
    import time

    from ciphernav.fhe.ops.conv2d import correlate

    frames = np.asarray(frames, float)
    ctx = Context.create(params)
    plan = plan_hft_conv(frames.shape[2:], weight, bias, tuple(stride), tuple(padding),
                         ctx.slots, None, row_levels, col_levels)
    if plan.depth > params.depth:
        raise ValueError(f"the HFT convolution needs depth {plan.depth}, params hold "
                         f"{params.depth}")
    t0 = time.perf_counter()
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, plan.rotations())
    keygen = time.perf_counter() - t0
    seconds, mae, worst, used = [], [], 0.0, 0
    for x in frames:
        rows = [ctx.encrypt(keys.public, v) for v in encode_rows(x, plan.n, ctx.slots)]
        t0 = time.perf_counter()
        out = apply_hft_conv(ctx, plan, rows)
        seconds.append(time.perf_counter() - t0)
        used = max(used, max(ctx.levels_used(c) for g in out for c in g))
        got = decode_output(plan, [[ctx.decrypt(keys.secret, c) for c in g] for g in out])
        err = np.abs(got - correlate(x, weight, bias, tuple(stride), tuple(padding)))
        mae.append(float(err.mean()))
        worst = max(worst, float(err.max()))
    return {"ring_dim": params.ring_dim, "depth": params.depth,
            "scaling_bits": params.scaling_bits, "security": params.security_level,
            "row_pad": plan.n, "column_pad": plan.nh, "channel_groups": len(plan.groups),
            "depth_planned": plan.depth, "depth_used": used,
            "rotation_keys": len(plan.rotations()), "keygen_seconds": keygen,
            "seconds": {"median": float(np.median(seconds)), "all": seconds},
            "mae_vs_plain": float(np.mean(mae)), "max_abs_vs_plain": worst}
