import numpy as np

from ciphernav.fhe import packing
from ciphernav.fhe.kernels import linear
from ciphernav.fhe.kernels.dense import plan_dense


def _encrypted(ctx, keys, plan, lay, x):
    ctx.rotation_keygen(keys, plan.rotations())
    cts = [ctx.encrypt(keys.public, v) for v in packing.pack(lay, x)]
    out = linear.apply(ctx, plan, cts)
    return packing.unpack(plan.map.out, [ctx.decrypt(keys.secret, c) for c in out])


def test_encrypted_dense_matches_numpy(tiny_context):
    ctx, keys = tiny_context
    rng = np.random.default_rng(0)
    w, b, x = rng.normal(size=(20, 75)) / 8, rng.normal(size=20), rng.random(75)
    lay = packing.input_layout((75,), ctx.slots)
    got = _encrypted(ctx, keys, plan_dense(lay, w, b), lay, x)
    assert np.abs(got - (w @ x + b)).max() < 1e-5


def test_encrypted_dense_widening_layer(tiny_context):
    ctx, keys = tiny_context
    rng = np.random.default_rng(1)
    w, b, x = rng.normal(size=(40, 6)), rng.normal(size=40), rng.random(6)
    lay = packing.dense_output_layout(6, ctx.slots)
    got = _encrypted(ctx, keys, plan_dense(lay, w, b), lay, x)
    assert np.abs(got - (w @ x + b)).max() < 1e-5
