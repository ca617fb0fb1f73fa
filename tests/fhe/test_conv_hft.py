"""The paper's Fourier-domain convolution (kernels.fft, kernels.hft_plan, kernels.conv_hft)
on a small insecure ring."""

import numpy as np
import pytest

from ciphernav.bench.hft_conv import run_first_conv
from ciphernav.fhe import backend
from ciphernav.fhe.kernels import conv_hft as H
from ciphernav.fhe.kernels import fft as F
from ciphernav.fhe.kernels import hft_plan as HP
from ciphernav.fhe.ops.conv2d import correlate


@pytest.fixture(scope="module")
def hft_ctx(insecure_ckks):
    """Depth 10 (the unfolded HFT convolution at 2 + 2 levels per transform), ring 2^12."""
    params = backend.CKKSParams(insecure_ckks.ring_dim, 10, 40, 52, insecure_ckks.security_level)
    ctx = backend.Context.create(params)
    return ctx, ctx.keygen()


def _dec(ctx, keys, ct):
    return ctx.decrypt(keys.secret, ct)


def _cdec(ctx, keys, z):
    re = _dec(ctx, keys, z[0])
    return re + 1j * _dec(ctx, keys, z[1]) if z[1] is not None else re


def test_cooley_tukey_factors_are_the_dft():
    for n in (2, 8, 64):
        x = np.random.default_rng(n).normal(size=n) + 1j
        y = x
        for m in F.dif_stages(n):
            assert len(F.diagonals(m)) <= 3
            y = m @ y
        assert np.allclose(y, np.fft.fft(x)[F.bitrev(n)])
        for levels in (1, 2, 3):
            f = x
            for m in F.forward_factors(n, levels):
                f = m @ f
            assert np.allclose(f, np.fft.fft(x)[F.bitrev(n)])
            back = f
            for m in F.inverse_factors(n, levels):
                back = m @ back
            assert np.allclose(back, x)


def test_encrypted_row_dft_and_inverse(hft_ctx):
    ctx, keys = hft_ctx
    n, slots = 16, ctx.slots
    x = np.random.default_rng(1).random(n)
    fwd = [HP.row_stage(m, slots, False) for m in F.forward_factors(n, 2)]
    inv = [HP.row_stage(m, slots, True) for m in F.inverse_factors(n, 2)]
    ctx.rotation_keygen(keys, set().union(*(s.rotations() for s in fwd + inv)))
    ct = ctx.encrypt(keys.public, np.tile(x, slots // n))
    spec = H.row_transform(ctx, (ct, None), fwd)
    got = _cdec(ctx, keys, spec)
    want = np.fft.fft(x)[F.bitrev(n)]
    assert np.abs(got - np.tile(want, slots // n)).max() < 1e-5
    back = _cdec(ctx, keys, H.row_transform(ctx, spec, inv))
    assert np.abs(back - np.tile(x, slots // n)).max() < 1e-5


def test_inverse_on_blocks_that_differ(hft_ctx):
    """Channel-batched blocks: block-cyclic rotations keep every block's transform apart."""
    ctx, keys = hft_ctx
    n, slots = 16, ctx.slots
    z = np.random.default_rng(2).normal(size=(slots // n, n)) + 1j * np.random.default_rng(
        3).normal(size=(slots // n, n))
    inv = [HP.row_stage(m, slots, True) for m in F.inverse_factors(n, 2)]
    ctx.rotation_keygen(keys, set().union(*(s.rotations() for s in inv)))
    zc = (ctx.encrypt(keys.public, z.real.ravel()), ctx.encrypt(keys.public, z.imag.ravel()))
    got = _cdec(ctx, keys, H.row_transform(ctx, zc, inv)).reshape(z.shape)
    want = np.fft.ifft(z[:, np.argsort(F.bitrev(n))], axis=1)
    # CKKS noise is fresh randomness at every encryption: 1.07e-5 was seen here once, so the
    # bound leaves room above the noise while still catching a wrong transform (errors ~1e-1)
    assert np.abs(got - want).max() < 1e-4


def test_encrypted_column_dft_across_ciphertexts(hft_ctx):
    ctx, keys = hft_ctx
    n, rows = 8, 6
    x = np.random.default_rng(4).random((rows, n))
    cts = [(ctx.encrypt(keys.public, np.tile(r, ctx.slots // n)), None) for r in x]
    padded = cts + [None] * (n - rows)
    out = H.column_transform(ctx, padded, F.forward_factors(n, 2))
    got = np.array([_cdec(ctx, keys, z)[:n] for z in out])
    xp = np.zeros((n, n))
    xp[:rows] = x
    assert np.abs(got - np.fft.fft(xp, axis=0)[F.bitrev(n)]).max() < 1e-5


def test_transpose_across_row_ciphertexts(hft_ctx):
    ctx, keys = hft_ctx
    rows, cols, period = 5, 8, 8
    x = np.random.default_rng(5).random((rows, cols))
    ctx.rotation_keygen(keys, HP.transpose_rotations(rows, cols, ctx.slots))
    cts = [ctx.encrypt(keys.public, np.tile(r, ctx.slots // period)) for r in x]
    out = H.transpose(ctx, cts, cols, period)
    got = np.array([_dec(ctx, keys, c)[:rows] for c in out])
    assert got.shape == (cols, rows)
    assert np.abs(got - x.T).max() < 1e-5


@pytest.mark.parametrize("stride,shift", [(1, 0), (2, 3), (4, 15)])
def test_strided_extraction(hft_ctx, stride, shift):
    ctx, keys = hft_ctx
    n, blocks, width = 16, 3, 3
    z = np.random.default_rng(stride).random(ctx.slots)
    ctx.rotation_keygen(keys, [shift, shift - n])
    out = _dec(ctx, keys, H.extract_strided(ctx, ctx.encrypt(keys.public, z), n, shift, stride,
                                            width, blocks))
    zb, ob = z.reshape(-1, n), out.reshape(-1, n)
    for b in range(zb.shape[0]):
        want = np.zeros(n)
        if b < blocks:
            j = np.arange(width) * stride
            want[j] = np.roll(zb[b], -shift)[j]
        assert np.abs(ob[b] - want).max() < 1e-5


@pytest.mark.parametrize("shape,k,s,p,fold", [((16, 16), 8, 4, 0, True),
                                               ((10, 16), 4, 2, 0, True),
                                               ((10, 14), 3, 1, 0, True),
                                               ((9, 13), 3, 1, 1, False)])
def test_hft_convolution_matches_numpy(hft_ctx, shape, k, s, p, fold):
    ctx, keys = hft_ctx
    rng = np.random.default_rng(k + s)
    x = rng.random((1, *shape))
    w, b = rng.normal(size=(3, 1, k, k)) / k, rng.normal(size=3)
    plan = HP.plan_hft_conv(shape, w, b, (s, s), (p, p), ctx.slots, fold=fold)
    ctx.rotation_keygen(keys, plan.rotations())
    rows = [ctx.encrypt(keys.public, v) for v in HP.encode_rows(x, plan.n, ctx.slots)]
    out = H.apply_hft_conv(ctx, plan, rows)
    assert ctx.level(out[0][0]) <= plan.depth
    got = HP.decode_output(plan, [[_dec(ctx, keys, c) for c in g] for g in out])
    want = correlate(x, w, b, (s, s), (p, p))
    assert got.shape == want.shape
    assert np.abs(got - want).max() <= 1e-3


@pytest.mark.parametrize("k,s,p", [(4, 2, 0), (3, 1, 1)])
def test_spatial_baseline_matches_numpy(hft_ctx, k, s, p):
    ctx, keys = hft_ctx
    rng = np.random.default_rng(7)
    x = rng.random((1, 9, 13))
    w, b = rng.normal(size=(3, 1, k, k)), rng.normal(size=3)
    plan = HP.plan_spatial_conv((9, 13), w, b, (s, s), (p, p), ctx.slots)
    ctx.rotation_keygen(keys, plan.rotations())
    rows = [ctx.encrypt(keys.public, v) for v in HP.encode_rows(x, plan.n, ctx.slots)]
    out = H.apply_spatial_conv(ctx, plan, rows)
    got = HP.decode_output(plan, [[_dec(ctx, keys, c) for c in g] for g in out])
    assert np.abs(got - correlate(x, w, b, (s, s), (p, p))).max() < 1e-5


def test_run_first_conv_figures(insecure_ckks):
    rng = np.random.default_rng(11)
    frames = rng.random((2, 1, 9, 12))
    w, b = rng.normal(size=(2, 1, 4, 4)), rng.normal(size=2)
    params = backend.CKKSParams(insecure_ckks.ring_dim, 8, 40, 52, insecure_ckks.security_level)
    fig = run_first_conv(params, w, b, (2, 2), (0, 0), frames)
    assert fig["max_abs_vs_plain"] <= 1e-3
    assert fig["depth_used"] <= fig["depth_planned"] == 8
    assert len(fig["seconds"]["all"]) == 2


def test_rowwise_layouts_feed_the_packed_kernels(simulate):
    """Row-wise -> packed: the HFT output layout is an input layout for dense/conv maps."""
    from ciphernav.fhe import packing
    from ciphernav.fhe.kernels.linear import prepare

    rng = np.random.default_rng(12)
    x = rng.random((1, 5, 9))
    lay = packing.rowwise_slots_layout(x.shape, 64, 16)
    assert np.allclose(packing.unpack(lay, packing.pack(lay, x)), x)
    assert np.allclose(packing.pack(lay, x)[2], np.tile(np.r_[x[0, 2], np.zeros(7)], 4))
    y = rng.random((6, 3, 4))
    out = packing.channel_block_layout(y.shape, 64, 16, 2)
    vecs = packing.pack(out, y)
    assert len(vecs) == 2 * 3 and np.allclose(packing.unpack(out, vecs), y)
    w, b = rng.normal(size=(5, y.size)), rng.normal(size=5)
    plan = prepare(packing.dense_map(out, w, b))
    got = packing.unpack(plan.map.out, simulate(plan, vecs))
    assert np.allclose(got, w @ y.ravel() + b)
    wc, bc = rng.normal(size=(2, 6, 2, 2)), rng.normal(size=2)
    cplan = prepare(packing.conv_map(out, wc, bc, (1, 1), (0, 0)))
    got = packing.unpack(cplan.map.out, simulate(cplan, vecs))
    assert np.allclose(got, correlate(y, wc, bc, (1, 1), (0, 0)))


def test_paper_literal_transpose_path(hft_ctx):
    """Steps (ii)-(iv) by transposes and a row HFT of the transpose: the same convolution."""
    ctx, keys = hft_ctx
    rng = np.random.default_rng(13)
    x = rng.random((1, 6, 10))
    w, b = rng.normal(size=(2, 1, 3, 3)), rng.normal(size=2)
    plan = HP.plan_hft_conv((6, 10), w, b, (1, 1), (0, 0), ctx.slots, column="transpose")
    assert plan.depth == 10
    ctx.rotation_keygen(keys, plan.rotations())
    rows = [ctx.encrypt(keys.public, v) for v in HP.encode_rows(x, plan.n, ctx.slots)]
    spec = H.spectrum(ctx, plan, rows)
    want = np.fft.fft2(np.pad(x[0], ((0, plan.nh - 6), (0, plan.n - 10))))
    want = want[F.bitrev(plan.nh)][:, F.bitrev(plan.n)]
    got = np.array([_cdec(ctx, keys, z)[:plan.n] for z in spec])
    # CKKS's encryption noise is fresh each run (OpenFHE's sampler takes no seed): after this
    # path's 10 levels it has reached 1.1e-05 on spectra of magnitude up to ~30
    assert np.abs(got - want).max() < 3e-5
    out = [H.apply_filters(ctx, plan, spec, 0)]
    got = HP.decode_output(plan, [[_dec(ctx, keys, c) for c in g] for g in out])
    assert np.abs(got - correlate(x, w, b, (1, 1), (0, 0))).max() <= 1e-3

