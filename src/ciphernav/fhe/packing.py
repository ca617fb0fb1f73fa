"""Slot layouts and sparse diagonals (pure numpy).

A `Layout` says where each value of a logical tensor lives: ciphertext index and slot, with
values repeated every `period` slots (period == slots when not replicated). Layouts used:

- the packed input layout: a (C, H, W) frame on a *canvas* (row pitch W), each channel in a
  power-of-two block, replicated over the free blocks so every block can feed an output channel;
- the canvas layout of a strided convolution: output (o, i, j) at base[o] + i*s*R0 + j*s with
  the output channels interleaved in the stride holes (s*s channels per block) - the stride
  is a mask folded into the weights, no rotation or extraction is spent on it;
- the dense output layout: slots 0..n-1, replicated with period m = next power of two;
- the paper's row-wise layout: one image row per ciphertext, padded to 256 slots (reproducible
  mode for the Fourier-domain convolution of `kernels.conv_hft`).

`LinearMap` holds a linear layer as generalised diagonals (Halevi-Shoup): for output
ciphertext o, y_o = sum_{i, d} diag_{o,i,d} * rot(x_i, d) (+ bias), followed by an optional
rotate-and-sum fold. Diagonals are built sparsely, straight from the kernel entries; no dense
matrix of the layer is ever formed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import overload

import numpy as np


def next_pow2(n: int) -> int:
    """Smallest power of two >= n."""
    return 1 << max(0, int(n - 1).bit_length())


@dataclass
class Canvas:
    """Image placement: (c, y, z) at base[c] + y * step * row_pitch + z * step in ct chan_ct[c]."""

    row_pitch: int
    step: int
    block: int
    base: np.ndarray
    chan_ct: np.ndarray


@dataclass
class Layout:
    """Where each value (flat, C order) of a tensor of `shape` lives."""

    shape: tuple[int, ...]
    slots: int
    num_cts: int
    ct: np.ndarray
    slot: np.ndarray
    period: int
    canvas: Canvas | None = None

    @property
    def size(self) -> int:
        """Number of logical values."""
        return int(np.prod(self.shape))

    def reshaped(self, shape: tuple[int, ...]) -> Layout:
        """The same slots seen as another logical shape (flatten/reshape are free)."""
        canvas = self.canvas if len(shape) == 3 and shape == self.shape else None
        return Layout(tuple(shape), self.slots, self.num_cts, self.ct, self.slot, self.period,
                      canvas)


def canvas_layout(shape: tuple[int, int, int], slots: int, canvas: Canvas,
                  period: int) -> Layout:
    """Materialise a canvas placement into per-value (ct, slot) arrays."""
    c, h, w = shape
    y = np.arange(h)[None, :, None]
    z = np.arange(w)[None, None, :]
    slot = canvas.base[:, None, None] + (y * canvas.row_pitch + z) * canvas.step
    ct = np.broadcast_to(canvas.chan_ct[:, None, None], (c, h, w))
    return Layout(shape, slots, int(canvas.chan_ct.max()) + 1, ct.reshape(-1).astype(np.int64),
                  slot.reshape(-1).astype(np.int64), period, canvas)


def input_layout(shape: tuple[int, ...], slots: int) -> Layout:
    """The packed layout the client encrypts an observation in.

    (C, H, W): each channel a row-major H x W image in a block of next_pow2(H*W) slots; if all
    channels fit one ciphertext they are replicated over the remaining blocks.
    (n,): slots 0..n-1, replicated with period next_pow2(n) when it fits one ciphertext.
    """
    if len(shape) == 3:
        c, h, w = shape
        block = next_pow2(h * w)
        if block > slots:
            raise ValueError(f"one {h}x{w} channel needs {block} slots, the ring gives {slots}")
        per_ct = slots // block
        idx = np.arange(c)
        canvas = Canvas(w, 1, block, (idx % per_ct) * block, idx // per_ct)
        period = block * next_pow2(c) if c <= per_ct else slots
        return canvas_layout((c, h, w), slots, canvas, period)
    n = int(np.prod(shape))
    f = np.arange(n)
    period = next_pow2(n) if n <= slots else slots
    return Layout(tuple(shape), slots, (n + slots - 1) // slots, f // slots, f % slots, period)


def conv_output_layout(inp: Layout, cout: int, ho: int, wo: int,
                       stride: tuple[int, int]) -> Layout:
    """Where a convolution's output goes.

    On a canvas input with equal strides s, output channels interleave in the s*s stride holes
    of each block (step' = step * s), filling blocks then ciphertexts. Otherwise channels are
    packed channel-major, each in a contiguous run of ho*wo slots.
    """
    slots = inp.slots
    cv = inp.canvas
    if cv is not None and stride[0] == stride[1]:
        step = cv.step * stride[0]
        fits = step * wo <= cv.row_pitch and step * ho * cv.row_pitch <= cv.block
        if fits:
            holes = [a * cv.row_pitch + b for a in range(step) for b in range(step)]
            per_block, per_ct = len(holes), slots // cv.block
            o = np.arange(cout)
            blk = o // per_block
            base = (blk % per_ct) * cv.block + np.asarray(holes)[o % per_block]
            canvas = Canvas(cv.row_pitch, step, cv.block, base, blk // per_ct)
            return canvas_layout((cout, ho, wo), slots, canvas, slots)
    run = ho * wo
    if run > slots:
        raise ValueError(f"a {ho}x{wo} output channel does not fit {slots} slots")
    per_ct = slots // run
    o = np.arange(cout)
    canvas = Canvas(wo, 1, run, (o % per_ct) * run, o // per_ct)
    return canvas_layout((cout, ho, wo), slots, canvas, slots)


def dense_output_layout(n_out: int, slots: int) -> Layout:
    """Dense output: slots 0..n_out-1 of one ciphertext, period next_pow2(n_out)."""
    m = next_pow2(n_out)
    if m > slots:
        raise ValueError(f"dense output of {n_out} values does not fit {slots} slots")
    f = np.arange(n_out)
    return Layout((n_out,), slots, 1, np.zeros(n_out, np.int64), f, m)


def rowwise_layout(shape: tuple[int, int, int], pad: int = 256) -> Layout:
    """The paper's layout: row (c, y) of a (C, H, W) tensor in its own ciphertext of `pad` slots."""
    c, h, w = shape
    if w > pad:
        raise ValueError(f"rows of {w} values do not fit {pad} slots")
    f = np.arange(c * h * w)
    return Layout(tuple(shape), pad, c * h, f // w, f % w, pad)


def pack(layout: Layout, x: np.ndarray) -> list[np.ndarray]:
    """Slot vectors (one per ciphertext) holding `x` in `layout`, replicas filled."""
    x = np.asarray(x, dtype=float).reshape(-1)
    if x.size != layout.size:
        raise ValueError(f"{x.size} values do not match layout of shape {layout.shape}")
    vecs = [np.zeros(layout.slots) for _ in range(layout.num_cts)]
    for k in range(layout.num_cts):
        sel = layout.ct == k
        for r in range(0, layout.slots, layout.period):
            vecs[k][layout.slot[sel] % layout.period + r] = x[sel]
    return vecs


def unpack(layout: Layout, vecs: list[np.ndarray]) -> np.ndarray:
    """The logical tensor read back from slot vectors in `layout`."""
    if len(vecs) != layout.num_cts:
        raise ValueError(f"layout has {layout.num_cts} ciphertexts, got {len(vecs)}")
    out = np.empty(layout.size)
    for k in range(layout.num_cts):
        sel = layout.ct == k
        out[sel] = np.asarray(vecs[k])[layout.slot[sel]]
    return out.reshape(layout.shape)


@dataclass
class LinearMap:
    """A linear layer as diagonals: y_o = fold(sum_{i,d} diag[(o,i)][d] * rot(x_i, d)) + bias_o.

    `diags[(o, i)]` is (offsets d, values [len(d), slots]); `fold` are rotation amounts r
    applied as y <- y + rot(y, r) in order; `bias[o]` is a slot vector (or None).
    """

    slots: int
    in_cts: int
    out: Layout
    diags: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]
    bias: list[np.ndarray | None]
    fold: list[int] = field(default_factory=list)

    @property
    def num_diagonals(self) -> int:
        """Number of plaintext diagonals (= plaintext multiplications)."""
        return sum(len(d) for d, _ in self.diags.values())


@overload
def signed(d: np.ndarray, slots: int) -> np.ndarray: ...
@overload
def signed(d: int, slots: int) -> int: ...
def signed(d: np.ndarray | int, slots: int) -> np.ndarray | int:
    """Rotation amounts as representatives in (-slots/2, slots/2]."""
    d = np.mod(d, slots)
    return np.where(d > slots // 2, d - slots, d) if isinstance(d, np.ndarray) else (
        d - slots if d > slots // 2 else d)


def _group(dst_ct: np.ndarray, src_ct: np.ndarray, d: np.ndarray, dst_slot: np.ndarray,
           val: np.ndarray, slots: int) -> dict[tuple[int, int], tuple[np.ndarray, np.ndarray]]:
    keep = val != 0
    dst_ct, src_ct, d, dst_slot, val = (a[keep] for a in (dst_ct, src_ct, d, dst_slot, val))
    out: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    pair = dst_ct * (int(src_ct.max(initial=0)) + 1) + src_ct
    for key in np.unique(pair):
        sel = pair == key
        ds, inv = np.unique(d[sel], return_inverse=True)
        values = np.zeros((len(ds), slots))
        np.add.at(values, (inv, dst_slot[sel]), val[sel])
        o, i = int(dst_ct[sel][0]), int(src_ct[sel][0])
        out[(o, i)] = (signed(ds, slots).astype(np.int64), values)
    return out


def conv_map(inp: Layout, weight: np.ndarray, bias: np.ndarray, stride: tuple[int, int],
             padding: tuple[int, int], out: Layout | None = None) -> LinearMap:
    """Diagonals of a convolution from layout `inp` to `out` (chosen if not given).

    Entry (o,i,j) <- w[o,c,di,dj] * x[c, i*sh+di-ph, j*sw+dj-pw] sits on diagonal
    d = slot(x) - slot(y) (of the replica of x in y's period block); zero padding is simply
    absent entries.
    """
    c_in, h, w = inp.shape
    cout, _, kh, kw = weight.shape
    (sh, sw), (ph, pw) = stride, padding
    ho, wo = (h + 2 * ph - kh) // sh + 1, (w + 2 * pw - kw) // sw + 1
    out = out or conv_output_layout(inp, cout, ho, wo, stride)
    slots = inp.slots
    o, i, j, c, di, dj = np.meshgrid(np.arange(cout), np.arange(ho), np.arange(wo),
                                     np.arange(c_in), np.arange(kh), np.arange(kw),
                                     indexing="ij")
    y, z = i * sh + di - ph, j * sw + dj - pw
    ok = (y >= 0) & (y < h) & (z >= 0) & (z < w)
    o, i, j, c, di, dj, y, z = (a[ok] for a in (o, i, j, c, di, dj, y, z))
    dst = (o * ho + i) * wo + j
    src = (c * h + y) * w + z
    dst_slot, dst_ct = out.slot[dst], out.ct[dst]
    p = inp.period
    src_slot = inp.slot[src] % p + p * (dst_slot // p)
    val = weight[o, c, di, dj]
    diags = _group(dst_ct, inp.ct[src], src_slot - dst_slot, dst_slot, val, slots)
    biases: list[np.ndarray | None] = []
    for k in range(out.num_cts):
        vec = np.zeros(slots)
        sel = out.ct == k
        vec[out.slot[sel]] = np.repeat(bias, ho * wo)[sel]
        biases.append(vec)
    return LinearMap(slots, inp.num_cts, out, diags, biases)


def dense_map(inp: Layout, weight: np.ndarray, bias: np.ndarray) -> LinearMap:
    """Diagonals of y = W x + b from any layout `inp` to the dense output layout.

    Hybrid diagonal method (Juvekar et al., GAZELLE 2018): with m = next_pow2(n_out) and
    n = max(period, m), diag_k[s] = W[s mod m, col((s + k) mod n)] for k < m, then
    log2(n / m) rotate-and-sum steps fold the n/m partial sums; the result repeats with period m.
    """
    n_out, n_in = weight.shape
    slots = inp.slots
    out = dense_output_layout(n_out, slots)
    m = out.period
    p = inp.period if inp.num_cts == 1 else slots
    n = max(p, m)
    inv = -np.ones((inp.num_cts, p), np.int64)
    inv[inp.ct, inp.slot % p] = np.arange(inp.size)
    wfull = np.zeros((m, n_in + 1))
    wfull[:n_out, :n_in] = weight
    s = np.arange(n)
    diags: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
    for ct in range(inp.num_cts):
        ks, vals = [], []
        for k in range(m):
            col = (s + k) % n
            f = np.where(col < p, inv[ct, np.minimum(col, p - 1)], -1)
            v = wfull[s % m, np.where(f >= 0, f, n_in)]
            if np.any(v):
                ks.append(k)
                vals.append(np.tile(v, slots // n))
        if ks:
            diags[(0, ct)] = (np.asarray(ks, np.int64), np.asarray(vals))
    bvec = np.zeros(m)
    bvec[:n_out] = bias
    fold = [m << t for t in range(int(np.log2(n // m)))]
    return LinearMap(slots, inp.num_cts, out, diags, [np.tile(bvec, slots // m)], fold)


def dense_block_map(inp: Layout, weight: np.ndarray, bias: np.ndarray) -> LinearMap | None:
    """y = W x + b in one plaintext product when x repeats with period p and n_out * p fits.

    Block i (slots p*i .. p*i + p - 1) multiplies its copy of x by row i of W, then log2(p)
    rotate-and-sum steps (1, 2, .., p/2) leave y_i in slot p*i: a strided output, not
    replicated (the other slots hold partial sums, which the next layer's plaintexts zero).
    None when the input is not one replicated ciphertext or the blocks do not fit.
    """
    n_out, n_in = weight.shape
    slots, p = inp.slots, inp.period
    if inp.num_cts != 1 or p >= slots or n_out * p > slots or np.any(inp.slot >= p):
        return None
    vals = np.zeros(slots)
    rows = np.arange(n_out)[:, None]
    vals[(p * rows + inp.slot[None, :]).ravel()] = weight.ravel()
    f = np.arange(n_out)
    out = Layout((n_out,), slots, 1, np.zeros(n_out, np.int64), p * f, slots)
    bvec = np.zeros(slots)
    bvec[p * f] = bias
    fold = [1 << t for t in range(int(np.log2(p)))]
    return LinearMap(slots, 1, out, {(0, 0): (np.zeros(1, np.int64), vals[None, :])}, [bvec],
                     fold)


def strided_stride(inp: Layout) -> int:
    """q when the input holds value i in slot q*i of one ciphertext (q >= 2), else 0."""
    if inp.num_cts != 1 or inp.size < 2 or inp.slot[0] != 0:
        return 0
    q = int(inp.slot[1])
    return q if q >= 2 and np.array_equal(inp.slot, q * np.arange(inp.size)) else 0


def dense_strided_map(inp: Layout, weight: np.ndarray, bias: np.ndarray) -> LinearMap | None:
    """y = W x + b from a strided input (x_i in slot q*i) to the compact output (y_j in slot j).

    y' = sum_j D_j * rot(x, -j) with D_j[q*i + j] = W[j, i], then log2(next_pow2(n_in))
    rotate-and-sum steps q, 2q, ...: n_out - 1 hoisted rotations, n_out products. None when
    the input is not strided, q < next_pow2(n_out) or the sums do not fit one ciphertext.
    """
    n_out, n_in = weight.shape
    q, slots = strided_stride(inp), inp.slots
    m, k = next_pow2(n_out), next_pow2(n_in)
    if not q or q < m or q * k > slots:
        return None
    i = np.arange(n_in)
    vals = np.zeros((n_out, slots))
    for j in range(n_out):
        vals[j, q * i + j] = weight[j]
    f = np.arange(n_out)
    out = Layout((n_out,), slots, 1, np.zeros(n_out, np.int64), f, slots)
    bvec = np.zeros(slots)
    bvec[:n_out] = bias
    fold = [q << t for t in range(int(np.log2(k)))]
    offsets = np.asarray(signed(-f, slots), np.int64)
    return LinearMap(slots, 1, out, {(0, 0): (offsets, vals)}, [bvec], fold)


@dataclass(frozen=True)
class BSGS:
    """Baby-step giant-step split of diagonal offsets: d = g + b, b in [0, n1), g = d - b."""

    n1: int
    baby: tuple[int, ...]
    giant: tuple[int, ...]


def giant_chain(giants: Sequence[int], slots: int) -> tuple[list[int], list[int], int]:
    """Horner order of the giant steps g_0 < ... < g_{K-1} (signed): y = rot(I_0 + rot(I_1 +
    ... + rot(I_{K-1}, g_{K-1} - g_{K-2}) ..., g_1 - g_0), g_0).

    The same K or K-1 key switches as rotating each inner sum by its own g_k, but the keys are
    only the distinct gaps and g_0 (a dense layer's evenly spaced giants need two, not K).
    Returns (the giants ascending, gaps[k] = g_{k+1} - g_k, the final rotation g_0).
    """
    gs = sorted({int(signed(g, slots)) for g in giants})
    gaps = [int(signed(hi - lo, slots)) for lo, hi in zip(gs, gs[1:])]
    return gs, gaps, gs[0] if gs else 0


def chain_rotations(giants: Sequence[int], slots: int) -> set[int]:
    """The rotation keys `giant_chain` uses."""
    _, gaps, last = giant_chain(giants, slots)
    return {r for r in (*gaps, last) if r % slots}


def bsgs_split(offsets: np.ndarray, slots: int, out_cts: int = 1, max_n1: int = 4096,
               max_keys: int = 0) -> BSGS:
    """The baby size n1 minimising key switches |baby| + out_cts * |giant| (then keys).

    Halevi-Shoup's BSGS with hoisted baby steps: baby rotations of each input are shared by all
    outputs, giant rotations are paid per output ciphertext, along `giant_chain` (keys: the
    baby steps, the giants' gaps and the first giant). `max_keys` > 0: only splits needing at
    most that many keys (fewest keys if none does), for layers whose keys are loaded one layer
    at a time (`fhe.keystore`): a smaller baby set trades key switches for resident keys.
    """
    d = np.unique(np.asarray(signed(np.asarray(offsets, np.int64), slots)))
    best: tuple[tuple[int, int, int], int] | None = None
    for n1 in range(1, min(max_n1, slots) + 1):
        b = np.mod(d, n1)
        nb = len(np.unique(b[b != 0]))
        g = np.unique(d - b)
        ng = len(g[g != 0])
        keys = nb + len(chain_rotations(g.tolist(), slots))
        over = max(0, keys - max_keys) if max_keys > 0 else 0
        cost = (over, nb + out_cts * ng, keys)
        if best is None or cost < best[0]:
            best = (cost, n1)
    assert best is not None
    n1 = best[1]
    b = np.mod(d, n1)
    return BSGS(n1, tuple(int(v) for v in np.unique(b)),
                tuple(int(v) for v in np.unique(d - b)))


def rowwise_slots_layout(shape: tuple[int, int, int], slots: int, pad: int = 256) -> Layout:
    """The paper's row-wise layout on a ring of `slots` slots: row (c, y) of a (C, H, W) tensor
    in its own ciphertext, zero-padded to `pad` and replicated with period `pad` (so a rotation
    by d < pad is a cyclic shift of every row; `pack` fills the replicas)."""
    if slots % pad:
        raise ValueError(f"pad {pad} does not divide {slots} slots")
    lay = rowwise_layout(shape, pad)
    return Layout(lay.shape, slots, lay.num_cts, lay.ct, lay.slot, pad)


def channel_block_layout(shape: tuple[int, int, int], slots: int, pad: int,
                         stride: int) -> Layout:
    """The row-wise convolution output of `kernels.conv_hft` (HFT and spatial methods):
    (o, i, j) in ciphertext (o // G) * H + i, slot (o % G) * pad + j * stride, G = slots // pad
    channels per ciphertext (one `pad`-slot block each). Any packed kernel (`conv_map`,
    `dense_map`) takes it as its input layout, which is the row-wise -> packed conversion."""
    c, h, w = shape
    per = slots // pad
    if (w - 1) * stride >= pad:
        raise ValueError(f"{w} outputs at stride {stride} do not fit a {pad}-slot block")
    o, i, j = np.meshgrid(np.arange(c), np.arange(h), np.arange(w), indexing="ij")
    ct = (o // per) * h + i
    slot = (o % per) * pad + j * stride
    return Layout((c, h, w), slots, int(ct.max()) + 1, ct.reshape(-1).astype(np.int64),
                  slot.reshape(-1).astype(np.int64), slots)
