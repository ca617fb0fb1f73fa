import numpy as np

from ciphernav.fhe import packing
from ciphernav.fhe.kernels.conv import plan_conv
from ciphernav.fhe.kernels.dense import plan_dense
from ciphernav.fhe.ops.conv2d import correlate


def test_pack_unpack_round_trip_with_replicas():
    lay = packing.input_layout((1, 5, 7), 256)
    x = np.arange(35.0).reshape(1, 5, 7)
    vecs = packing.pack(lay, x)
    assert lay.period == 64 and len(vecs) == 1
    assert np.array_equal(vecs[0][64:64 + 35], x.ravel())
    assert np.array_equal(packing.unpack(lay, vecs), x)


def test_rowwise_layout_puts_one_row_per_ciphertext():
    lay = packing.rowwise_layout((2, 3, 150))
    vecs = packing.pack(lay, np.ones((2, 3, 150)))
    assert len(vecs) == 6 and vecs[0].size == 256 and vecs[0][150:].sum() == 0


def test_strided_conv_interleaves_channels_in_stride_holes_and_matches_plain(simulate):
    rng = np.random.default_rng(0)
    x = rng.random((1, 50, 150))
    w, b = rng.normal(size=(32, 1, 8, 8)), rng.normal(size=32)
    lay = packing.input_layout(x.shape, 16384)
    plan = plan_conv(lay, w, b, (4, 4), (0, 0))
    assert plan.map.out.num_cts == 1  # 2 blocks x 16 stride holes hold all 32 channels
    assert plan.map.num_diagonals == 121  # (8 + 3) * (8 + 3) offsets
    assert len(plan.rotations()) <= 26
    y = packing.unpack(plan.map.out, simulate(plan, packing.pack(lay, x)))
    assert np.allclose(y, correlate(x, w, b, (4, 4), (0, 0)))


def test_conv_with_padding_and_several_channels_matches_plain(simulate):
    rng = np.random.default_rng(1)
    x = rng.random((3, 9, 11))
    w, b = rng.normal(size=(5, 3, 3, 3)), rng.normal(size=5)
    lay = packing.input_layout(x.shape, 512)
    plan = plan_conv(lay, w, b, (2, 2), (1, 1))
    y = packing.unpack(plan.map.out, simulate(plan, packing.pack(lay, x)))
    assert np.allclose(y, correlate(x, w, b, (2, 2), (1, 1)))
    w2, b2 = rng.normal(size=(4, 5, 2, 2)), rng.normal(size=4)
    plan2 = plan_conv(plan.map.out, w2, b2, (1, 1), (0, 0))
    z = packing.unpack(plan2.map.out, simulate(plan2, simulate(plan, packing.pack(lay, x))))
    ref = correlate(correlate(x, w, b, (2, 2), (1, 1)), w2, b2, (1, 1), (0, 0))
    assert np.allclose(z, ref)


def test_dense_from_conv_layout_and_chained_dense_match_numpy(simulate):
    rng = np.random.default_rng(2)
    x = rng.random((4, 3, 5))
    lay = packing.conv_output_layout(packing.input_layout((1, 12, 20), 1024), 4, 3, 5, (4, 4))
    flat = lay.reshaped((60,))
    w1, b1 = rng.normal(size=(24, 60)), rng.normal(size=24)
    p1 = plan_dense(flat, w1, b1)
    y1 = simulate(p1, packing.pack(flat, x.ravel()))
    assert np.allclose(packing.unpack(p1.map.out, y1), w1 @ x.ravel() + b1)
    assert np.allclose(y1[0][32:56], y1[0][:24])  # replicated with period 32
    w2, b2 = rng.normal(size=(3, 24)), rng.normal(size=3)
    p2 = plan_dense(p1.map.out, w2, b2)
    y2 = packing.unpack(p2.map.out, simulate(p2, y1))
    assert np.allclose(y2, w2 @ (w1 @ x.ravel() + b1) + b2)


def test_dense_over_several_input_ciphertexts(simulate):
    rng = np.random.default_rng(3)
    lay = packing.input_layout((300,), 128)
    w, b = rng.normal(size=(10, 300)), rng.normal(size=10)
    x = rng.random(300)
    p = plan_dense(lay, w, b)
    assert lay.num_cts == 3
    assert np.allclose(packing.unpack(p.map.out, simulate(p, packing.pack(lay, x))), w @ x + b)


def test_bsgs_split_covers_every_offset():
    d = np.array([0, 3, 150, 153, 301, -2, -148])
    split = packing.bsgs_split(d, 1024)
    sums = {g + b for g in split.giant for b in split.baby}
    assert set(d.tolist()) <= sums


def test_giant_chain_needs_keys_for_the_gaps_and_the_first_giant_only():
    order, gaps, last = packing.giant_chain([40, -20, 0, 20, 60, 1024 - 40], 1024)
    assert order == [-40, -20, 0, 20, 40, 60]
    assert gaps == [20, 20, 20, 20, 20] and last == -40
    assert packing.chain_rotations([0, 16, 32, 48, 64], 1024) == {16}
    assert packing.chain_rotations([16, 48, 64], 1024) == {32, 16}


def test_the_horner_chain_sums_the_same_rotations_as_one_rotation_per_giant():
    rng = np.random.default_rng(3)
    slots, inner = 64, {g: rng.normal(size=64) for g in (-24, 8, 16, 28)}
    order, gaps, last = packing.giant_chain(list(inner), slots)
    acc = inner[order[-1]]
    for k in range(len(order) - 2, -1, -1):
        acc = np.roll(acc, -gaps[k]) + inner[order[k]]
    acc = np.roll(acc, -last)
    direct = sum(np.roll(v, -g) for g, v in inner.items())
    assert np.allclose(acc, direct)


def test_a_key_limit_trades_key_switches_for_fewer_keys_and_still_covers_every_offset():
    d = np.arange(0, 600, 3)
    free = packing.bsgs_split(d, 4096)
    capped = packing.bsgs_split(d, 4096, max_keys=6)

    def keys(s):
        return len({b for b in s.baby if b}) + len(packing.chain_rotations(s.giant, 4096))

    assert keys(capped) <= 6 < keys(free)
    assert len(capped.giant) > len(free.giant)
    assert set(d.tolist()) <= {g + b for g in capped.giant for b in capped.baby}
