"""Plans of the paper's Fourier-domain convolution and of its spatial baseline, in numpy.

Layout (paper, "Input Adaptations for FHE"): image row r of an H x W frame is one ciphertext,
zero-padded to N slots (a power of two, 256 for the 50 x 150 frames) and replicated with period
N over the ring's slots (`packing.rowwise_layout`, `encode_rows`).

`plan_hft_conv` prepares the paper's eq. `convolution`, y = G^-1{H(u) F(u)}, for
`kernels.conv_hft`: the forward row stages as plaintext diagonals (`RowStage`, `row_stage`,
from `kernels.fft`), the column factors, the filters' spectra (zero-padded filter, FFT in
plaintext, one per output channel, in bit-reversed order like the input's spectrum), the
inverse stages and the extraction.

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

`plan_spatial_conv` is the spatial-domain method the paper's Table `tab:conv_time` prices, on
the same layout and with the same output layout.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ciphernav.fhe.kernels.fft import bitrev, diagonals, forward_factors, inverse_factors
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


def transpose_rotations(rows: int, cols: int, slots: int) -> set[int]:
    """Rotation keys `transpose` needs."""
    return {int(signed(-i, slots)) for i in range(1, rows)} | {
        int(signed(j, slots)) for j in range(1, cols)}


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
    c, h, w = x.shape
    return pack(rowwise_slots_layout((c, h, w), slots, n), x)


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
