import numpy as np

from ciphernav.fhe import packing
from ciphernav.fhe.kernels import linear
from ciphernav.fhe.kernels.conv import plan_conv
from ciphernav.fhe.ops.conv2d import correlate


def test_encrypted_strided_conv_matches_plain(tiny_context):
    ctx, keys = tiny_context
    rng = np.random.default_rng(0)
    x = rng.random((2, 10, 14))
    w, b = rng.normal(size=(6, 2, 4, 4)) / 4, rng.normal(size=6)
    lay = packing.input_layout(x.shape, ctx.slots)
    plan = plan_conv(lay, w, b, (2, 2), (1, 1))
    ctx.rotation_keygen(keys, plan.rotations())
    cts = [ctx.encrypt(keys.public, v) for v in packing.pack(lay, x)]
    out = linear.apply(ctx, plan, cts)
    got = packing.unpack(plan.map.out, [ctx.decrypt(keys.secret, c) for c in out])
    assert np.abs(got - correlate(x, w, b, (2, 2), (1, 1))).max() < 1e-5
