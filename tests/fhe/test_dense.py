from collections import Counter
from dataclasses import replace

import numpy as np

from ciphernav.fhe import backend, packing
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


def test_block_then_strided_dense_layers_match_numpy_in_plain_and_encrypted(tiny_context,
                                                                            simulate):
    ctx, keys = tiny_context
    rng = np.random.default_rng(2)
    w1, b1 = rng.normal(size=(16, 12)) / 4, rng.normal(size=16)
    w2, b2 = rng.normal(size=(3, 16)) / 4, rng.normal(size=3)
    x = rng.random(12)
    lay = packing.dense_output_layout(12, ctx.slots)  # period 16, as a dense layer leaves it
    m1 = packing.dense_block_map(lay, w1, b1)
    assert m1 is not None and m1.num_diagonals == 1 and len(m1.fold) == 4
    p1 = linear.prepare(m1)
    assert packing.strided_stride(p1.map.out) == 16
    m2 = packing.dense_strided_map(p1.map.out, w2, b2)
    assert m2 is not None and m2.num_diagonals == 3
    p2 = linear.prepare(m2)
    y1 = w1 @ x + b1
    v1 = simulate(p1, packing.pack(lay, x))
    np.testing.assert_allclose(packing.unpack(p1.map.out, v1), y1, atol=1e-12)
    v2 = simulate(p2, v1)  # the partial sums left in p1's other slots are zeroed by p2
    np.testing.assert_allclose(packing.unpack(p2.map.out, v2), w2 @ y1 + b2, atol=1e-12)
    ctx.rotation_keygen(keys, p1.rotations() | p2.rotations())
    cts = linear.apply(ctx, p2, linear.apply(ctx, p1, [ctx.encrypt(keys.public, v)
                                                       for v in packing.pack(lay, x)]))
    got = packing.unpack(p2.map.out, [ctx.decrypt(keys.secret, c) for c in cts])
    assert np.abs(got - (w2 @ y1 + b2)).max() < 1e-5


def test_plan_dense_takes_the_block_form_for_a_square_layer_on_a_replicated_input():
    slots = 8192
    rng = np.random.default_rng(3)
    lay = packing.dense_output_layout(64, slots)
    plan = plan_dense(lay, rng.normal(size=(64, 64)), np.zeros(64))
    assert plan.map.num_diagonals == 1 and len(plan.rotations()) == 6
    assert packing.dense_block_map(packing.input_layout((64,), 64), np.ones((2, 64)),
                                   np.zeros(2)) is None  # period == slots: no room for blocks


def test_a_wide_dense_layer_in_horner_form_needs_keys_for_its_baby_steps_and_giant_gaps_only():
    rng = np.random.default_rng(4)
    lay = packing.input_layout((1000,), 4096)
    plan = replace(plan_dense(lay, rng.normal(size=(64, 1000)), np.zeros(64)), lazy=False)
    giants = [g for g in plan.split.giant if g]
    assert len(giants) > 4
    expected = ({b for b in plan.split.baby if b} | packing.chain_rotations(plan.split.giant, 4096)
                | {packing.signed(r, 4096) for r in plan.map.fold})
    assert plan.rotations() == {int(packing.signed(r, 4096)) for r in expected}
    assert len(plan.rotations()) < len(plan.split.baby) + len(giants)


def test_a_dense_layer_under_a_key_limit_matches_numpy_with_fewer_keys(tiny_context):
    ctx, keys = tiny_context
    rng = np.random.default_rng(5)
    w, b, x = rng.normal(size=(16, 60)) / 8, rng.normal(size=16), rng.random(60)
    lay = packing.input_layout((60,), ctx.slots)
    free = linear.prepare(packing.dense_map(lay, w, b))
    capped = linear.prepare(packing.dense_map(lay, w, b), max_keys=3)
    assert len(capped.rotations()) < len(free.rotations())
    got = _encrypted(ctx, keys, capped, lay, x)
    assert np.abs(got - (w @ x + b)).max() < 1e-5


def test_lazy_giant_sums_match_numpy_and_horner_with_one_mod_down_and_a_key_per_giant(
        tiny_context):
    ctx, keys = tiny_context
    rng = np.random.default_rng(6)
    w, b, x = rng.normal(size=(64, 900)) / 30, rng.normal(size=64), rng.random(900)
    lay = packing.input_layout((900,), ctx.slots)
    lazy = linear.prepare(packing.dense_map(lay, w, b))
    horner = replace(lazy, lazy=False)
    giants = {int(packing.signed(g, ctx.slots)) for t in lazy.terms for g in t if g}
    assert lazy.lazy and len(giants) >= linear.LAZY_GIANTS
    assert giants <= lazy.rotations() and not giants <= horner.rotations()
    view, counter = backend.counting_context(ctx)
    got = _encrypted(view, keys, lazy, lay, x)
    calls = Counter()
    for (op, _), n in counter.counts.items():
        calls[op] += n
    assert calls["mod_down"] == len(lazy.terms) and calls["extended_rotate"] == len(giants)
    np.testing.assert_allclose(got, w @ x + b, atol=1e-5)
    np.testing.assert_allclose(got, _encrypted(ctx, keys, horner, lay, x), atol=1e-6)


def test_few_giants_or_a_key_limit_keep_the_horner_chain():
    rng = np.random.default_rng(7)
    lay = packing.input_layout((60,), 4096)
    w, b = rng.normal(size=(16, 60)), np.zeros(16)
    assert not linear.prepare(packing.dense_map(lay, w, b), max_keys=3).lazy
    narrow = linear.prepare(packing.dense_map(lay, w[:2], b[:2]))
    assert sum(1 for g in narrow.terms[0] if g) < linear.LAZY_GIANTS and not narrow.lazy
