"""The paper's convolution: homomorphic Fourier transform (HFT) on row-wise ciphertexts.

The paper's eq. `convolution`, y = G^-1{H(u) F(u)}, with the DFT of its eq. `dft`, on the
row-wise layout and the plan of `kernels.hft_plan`, in five steps:

(i)   HFT of every row: the Cooley-Tukey stages of `kernels.fft`, one level per group of
      stages, as plaintext diagonals times rotations (`apply_row_stage`).
(ii)  transpose across row ciphertexts, (iii) row HFT of the transpose, (iv) transpose back:
      together they are the H-point DFT along the columns. `transpose` implements (ii)/(iv)
      with masks and rotations (the paper's [zekri_transpose] step); the convolution itself
      evaluates (ii)-(iv) as the same Cooley-Tukey stages applied *across* the row ciphertexts
      (Y_u = sum_v C[u, v] X_v with scalar twiddles): identical result, no rotation at all,
      where two transposes would cost rows * cols masked products each (see `transpose`).
(v)   product with the filter's spectrum (one per output channel, all reusing the input's
      transform) and the inverse transform; then the strided extraction: rotate left by
      (N - p) % N (and rows down by p: a renumbering of ciphertexts), multiply by a 0/1 mask
      keeping slots j*s, j < W_out.

Complex slots: OpenFHE 1.6.1's Python binding encodes complex vectors only in a context made
with CCParamsCKKSRNS.SetCKKSDataType(COMPLEX); `backend.Context` makes REAL contexts (imaginary
parts are dropped). So every complex vector is carried as two real ciphertexts (re, im); a
complex plaintext diagonal costs 4 real products (2 on a real input) and every rotation is
paid twice (once when the input is real).

Depth: `HFTPlan.depth` (see `kernels.hft_plan`). Rotations: `HFTPlan.rotations`.
`apply_spatial_conv` evaluates the spatial baseline (`plan_spatial_conv`) on the same layout.
The measurement harness (encrypt, convolve, decrypt, compare) is `ciphernav.bench.hft_conv`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ciphernav.fhe.backend import Context
from ciphernav.fhe.kernels.fft import matrix_coeffs, needed_inputs
from ciphernav.fhe.kernels.hft_plan import HFTPlan, RowStage, SpatialPlan

#: a complex vector as two real ciphertexts (re, im); im None when the vector is real
CT = tuple[Any, Any]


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
    re, im = z
    return (None if re is None else ctx.rescale(re), None if im is None else ctx.rescale(im))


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
            zr = (None if rot[0] is None else rot[0][r], None if rot[1] is None else rot[1][r])
            key: tuple[Any, ...] | None = ("conv_hft", stage.uid, r) if cache else None
            acc = cadd(ctx, acc, cmul(ctx, zr, p, stage.real_only, key))
        assert acc is not None
        return acc
    babies = sorted({b for lst in stage.giants.values() for b, _ in lst})
    rot = [ctx.hoisted_rotations(part, babies) if part is not None else None for part in z]
    out: CT | None = None
    for g in sorted(stage.giants):
        inner: CT | None = None
        for b, p in stage.giants[g]:
            zb = (None if rot[0] is None else rot[0][b], None if rot[1] is None else rot[1][b])
            gkey: tuple[Any, ...] | None = ("conv_hft", stage.uid, g, b) if cache else None
            inner = cadd(ctx, inner, cmul(ctx, zb, p, stage.real_only, gkey))
        assert inner is not None
        ire, iim = inner
        out = cadd(ctx, out, (None if ire is None else ctx.rotate(ire, g),
                              None if iim is None else ctx.rotate(iim, g)))
    assert out is not None
    return out


def row_transform(ctx: Context, z: CT, stages: list[RowStage], rescale: bool = True) -> CT:
    """Apply the row stages in order (depth len(stages))."""
    for st in stages:
        z = apply_row_stage(ctx, z, st, rescale=rescale)
    return z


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
            x = rows[v]
            if x is None or not _nz(c):
                continue
            acc = cadd(ctx, acc, cmul(ctx, x, c, real_only))
        out[u] = acc
    return out


def column_transform(ctx: Context, rows: list[CT | None], mats: list[np.ndarray],
                     need: set[int] | None = None, rescale: bool = True) -> list[CT | None]:
    """The Cooley-Tukey factors `mats` applied across the row ciphertexts, pruned to `need`.

    Equals steps (ii)-(iv) of the paper (transpose, row HFT, transpose back). Depth len(mats).
    """
    needs = needed_inputs(mats, need)
    for m, nd in zip(mats, needs):
        rows = apply_column(ctx, rows, matrix_coeffs(m), m.shape[0], nd, rescale=rescale)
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
        coeff = {(u, v): m[u, v] * filt[v] for (u, v) in matrix_coeffs(m)}
        cur = apply_column(ctx, spec, coeff, m.shape[0], needs[0], rescale=er)
        rest = list(zip(inv[1:], needs[1:]))
    else:  # the paper: element-wise product, then the inverse transform
        cur = [None if z is None else cmul(ctx, z, filt[u]) for u, z in enumerate(spec)]
        rest = list(zip(inv, needs))
    for m, nd in rest:
        cur = apply_column(ctx, cur, matrix_coeffs(m), m.shape[0], nd, rescale=er)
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


def apply_spatial_conv(ctx: Context, plan: SpatialPlan, rows: list[Any]) -> list[list[Any]]:
    """Evaluate `plan_spatial_conv` on H row ciphertexts (layout of `apply_hft_conv`)."""
    need: dict[int, set[int]] = {}
    for taps in plan.taps:
        for row in taps:
            for r, k, _ in row:
                need.setdefault(r, set()).add(k)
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
