import os
import stat

import numpy as np
import pytest

from ciphernav.fhe import backend


def test_parameters_default_to_128_bit_security():
    p = backend.CKKSParams(1 << 14, 4, 40, 50)
    assert p.security_level == "HEStd_128_classic"
    assert backend.CKKSParams.from_dict(p.to_dict()) == p
    with pytest.raises(ValueError, match="unknown security level"):
        backend.security_level("HEStd_64_classic")


def test_smallest_ring_grows_with_depth_at_128_bit():
    shallow = backend.smallest_ring(backend.CKKSParams(0, 4, 33, 45))
    deep = backend.smallest_ring(backend.CKKSParams(0, 16, 33, 45))
    assert shallow == 1 << 14 and deep == 1 << 15


def test_hoisted_rotations_match_numpy(tiny_context):
    ctx, keys = tiny_context
    ctx.rotation_keygen(keys, [1, 7, -3])
    x = np.random.default_rng(0).random(ctx.slots)
    ct = ctx.encrypt(keys.public, x)
    for k, r in ctx.hoisted_rotations(ct, [0, 1, 7, -3]).items():
        assert np.abs(ctx.decrypt(keys.secret, r) - np.roll(x, -k)).max() < 1e-6


def test_serialisation_round_trips_to_a_server_context(tiny_context):
    ctx, keys = tiny_context
    ctx.rotation_keygen(keys, [2])
    x = np.random.default_rng(1).random(ctx.slots)
    blobs = {"ctx": backend.context_to_bytes(ctx), "pk": backend.public_key_to_bytes(keys),
             "mult": backend.eval_mult_keys_to_bytes(keys),
             "rot": backend.rotation_keys_to_bytes(keys)}
    ct_bytes = backend.ciphertext_to_bytes(ctx.encrypt(keys.public, x))
    server = backend.context_from_bytes(blobs["ctx"], ctx.params)
    pk = backend.public_key_from_bytes(blobs["pk"])
    backend.eval_mult_keys_from_bytes(blobs["mult"])
    backend.rotation_keys_from_bytes(blobs["rot"])
    ct = backend.ciphertext_from_bytes(ct_bytes)
    out = server.rotate(server.mult(ct, ct), 2)
    assert str(pk.GetKeyTag()) == ctx.key_tag(keys)
    back = backend.ciphertext_from_bytes(backend.ciphertext_to_bytes(out))
    assert np.abs(ctx.decrypt(keys.secret, back) - np.roll(x * x, -2)).max() < 1e-5


def test_an_adopted_ciphertext_keeps_its_values_and_the_zero_is_exact(tiny_context):
    ctx, keys = tiny_context
    x = np.random.default_rng(2).random(ctx.slots)
    pk = backend.public_key_from_bytes(backend.public_key_to_bytes(keys))
    zero = ctx.exact_zero(pk, level=1)
    # the decrypted zero is not 0.0: OpenFHE's CKKS decoding itself adds ~1e-9 here
    assert np.abs(ctx.decrypt(keys.secret, zero)).max() < 1e-8
    ct = backend.ciphertext_from_bytes(backend.ciphertext_to_bytes(
        ctx.encrypt(keys.public, x, level=1)))
    adopted = ctx.adopt(ct, zero)
    assert adopted.GetLevel() == ct.GetLevel() == 1
    np.testing.assert_allclose(ctx.decrypt(keys.secret, adopted), x, atol=1e-6)


@pytest.mark.parametrize("mangle", [
    lambda b: b"garbage",
    lambda b: b[:-7],
    lambda b: b[:80] + bytes(len(b) - 80),
    lambda b: backend.wrap_payload("ciphertext", bytes(4000)),
    lambda b: backend.wrap_payload("ciphertext", np.random.default_rng(0).bytes(5000)),
    lambda b: backend.wrap_payload("public_key", b[60:]),
])
def test_malformed_ciphertext_bytes_are_rejected(tiny_context, mangle):
    ctx, keys = tiny_context
    good = backend.ciphertext_to_bytes(ctx.encrypt(keys.public, np.zeros(4)))
    with pytest.raises(backend.SerializationError):
        backend.ciphertext_from_bytes(mangle(good))


def test_secret_key_file_is_private(tiny_context, tmp_path):
    ctx, keys = tiny_context
    path = backend.save_secret_key(keys, tmp_path / "client" / "secret.key")
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    ct = ctx.encrypt(keys.public, np.full(4, 0.25))
    assert ctx.decrypt(backend.load_secret_key(path), ct, 4) == pytest.approx([0.25] * 4, abs=1e-6)


def test_rescale_drops_one_level_and_keeps_the_values(tiny_context):
    ctx, keys = tiny_context
    x = np.random.default_rng(3).random(ctx.slots)
    sq = ctx.square(ctx.encrypt(keys.public, x))
    assert sq.GetNoiseScaleDeg() == 2 and ctx.level(sq) == 0
    r = ctx.rescale(sq)
    assert r.GetNoiseScaleDeg() == 1 and ctx.level(r) == 1
    assert ctx.mult_level(sq) == ctx.mult_level(r) == 1
    assert np.abs(ctx.decrypt(keys.secret, r) - x * x).max() < 1e-6
    fresh = ctx.encrypt(keys.public, x)
    assert ctx.rescale(fresh) is fresh


def test_cached_plaintexts_are_counted_and_products_match(tiny_context):
    ctx, keys = tiny_context
    ctx.clear_plaintexts()
    x = np.random.default_rng(4).random(ctx.slots)
    w = np.random.default_rng(5).random(ctx.slots)
    ct = ctx.rescale(ctx.square(ctx.encrypt(keys.public, x)))
    a = ctx.mult_plain_cached(ct, w, "w")
    b = ctx.mult_plain_cached(ct, w, "w")
    assert np.abs(ctx.decrypt(keys.secret, a) - x * x * w).max() < 1e-6
    assert np.abs(ctx.decrypt(keys.secret, b) - x * x * w).max() < 1e-6
    # one plaintext (plus the rescale's zero), each of depth + 1 - level limbs
    limbs = ctx.params.depth + 1 - 1
    assert ctx.plaintext_cache_bytes() == 2 * (limbs * ctx.params.ring_dim * 8 + ctx.slots * 16)
    ctx.clear_plaintexts()
    assert ctx.plaintext_cache_bytes() == 0


def test_rotation_key_bytes_are_counted_without_the_bytes(tiny_context):
    ctx, keys = tiny_context
    ctx.rotation_keygen(keys, [1, 5])
    assert backend.rotation_keys_nbytes(keys) == len(backend.rotation_keys_to_bytes(keys))


def test_thread_count_can_be_read_and_set():
    n = backend.set_threads(0)
    assert n >= 1
    assert backend.set_threads(1) == 1
    backend.set_threads(n)


def test_the_plaintext_cache_stops_at_its_budget(tiny_context):
    ctx, keys = tiny_context
    ctx.clear_plaintexts()
    one = (ctx.params.depth + 1) * ctx.params.ring_dim * 8 + ctx.slots * 16
    ctx.plaintext_budget = one
    try:
        ctx.cached_plaintext("a", np.ones(4), 0)
        pt = ctx.cached_plaintext("b", np.ones(4), 0)  # encoded, not kept
        assert pt is not None and ctx.plaintext_cache_bytes() == one
    finally:
        ctx.plaintext_budget = None
        ctx.clear_plaintexts()


def test_sparse_bootstrap_refreshes_a_ciphertext_of_8_slots(insecure_ckks):
    # the insecure test ring (tests only); one bootstrap here takes about 3 s
    depth = backend.bootstrap_depth([1, 1])
    p = backend.CKKSParams(insecure_ckks.ring_dim, depth + 3, 50, 56,
                           insecure_ckks.security_level, 0,
                           backend.BootstrapParams((8,), (1, 1)))
    ctx = backend.Context.create(p)
    keys = ctx.keygen()
    ctx.bootstrap_keygen(keys)
    x = np.tile(np.random.default_rng(8).random(8) * 2 - 1, ctx.slots // 8)
    ct = ctx.rescale(ctx.square(ctx.encrypt(keys.public, x, p.depth - 2)))
    assert ctx.level(ct) == p.depth - 1
    fresh = ctx.bootstrap(ct, 8)
    assert ctx.level(fresh) < ctx.level(ct)
    assert np.abs(ctx.decrypt(keys.secret, ctx.square(fresh)) - x**4).max() < 5e-3
    with pytest.raises(backend.BackendError, match="no bootstrapping"):
        ctx.bootstrap(ct, 16)


@pytest.mark.parametrize("depth,scaling,first,digits", [(6, 30, 40, 2), (9, 33, 45, 0),
                                                        (11, 28, 40, 4)])
def test_key_switching_key_bytes_match_a_serialised_rotation_key(depth, scaling, first, digits,
                                                                 insecure_ckks):
    p = backend.CKKSParams(insecure_ckks.ring_dim, depth, scaling, first,
                           insecure_ckks.security_level, digits)
    ctx = backend.Context.create(p)
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, [1])
    one = backend.rotation_keys_nbytes(keys)
    ctx.rotation_keygen(keys, [2])
    per_key = backend.rotation_keys_nbytes(keys) - one
    # the serialised key adds its index and a few bytes per polynomial to the payload
    estimate = backend.key_switching_key_bytes(p)
    assert 0 <= per_key - estimate < 0.002 * estimate
