"""The envelope and the session secrets, without a server."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from ciphernav.serve.wire import auth, shapes
from ciphernav.serve.wire.envelope import EnvelopeError, Kind, open_, peek, seal
from ciphernav.serve.wire.shapes import ForeignTag, ShapeError

KEY = b"k" * 32


def test_x25519_matches_rfc7748_vector_and_agrees():
    scalar = bytes.fromhex("a546e36bf0527c9d3b16154b82465edd62144c0ac1fc5a18506a2244ba449ac4")
    point = bytes.fromhex("e6db6867583030db3594c1a424b15f7c726624ec26b3353b10a903a6d0ab1c4c")
    assert auth.shared_secret(scalar, point).hex() == (
        "c3da55379de9c6908e94ea4df28d084f32eccf03491c71f754b4075577a28552")
    (a, pa), (b, pb) = auth.keypair(), auth.keypair()
    assert auth.shared_secret(a, pb) == auth.shared_secret(b, pa)
    with pytest.raises(ValueError, match="small order"):
        auth.shared_secret(a, bytes(32))
    with pytest.raises(ValueError, match="32-byte"):
        auth.shared_secret(a, bytes(31))


def test_hkdf_matches_rfc5869_case_1():
    okm = auth.derive_key(bytes.fromhex("0b" * 22), bytes.fromhex("000102030405060708090a0b0c"),
                    bytes.fromhex("f0f1f2f3f4f5f6f7f8f9"), 42)
    assert okm.hex() == ("3cb25f25faacd57a90434f64d0362f2a2d2d0a90cf1a5a4c5db02d56ecc4c5bf"
                         "34007208d5b887185865")


def test_envelope_round_trip_and_header():
    data = seal(Kind.OBSERVATION, [b"abc", b"", b"x" * 1000], seq=7, key=KEY, session_id="s")
    assert peek(data) == (Kind.OBSERVATION, 7)
    msg = open_(data, Kind.OBSERVATION, key=KEY, session_id="s")
    assert msg.parts == [b"abc", b"", b"x" * 1000] and msg.seq == 7


@pytest.mark.parametrize("mangle, match", [
    (lambda d: d[:-1], "declares"),
    (lambda d: d + b"\0", "declares"),
    (lambda d: d[:10], "too short"),
    (lambda d: b"XXXX" + d[4:], "magic"),
    (lambda d: d[:4] + b"\x09" + d[5:], "version"),
    (lambda d: d[:5] + b"\x03" + d[6:], "expected a OBSERVATION"),
    (lambda d: d[:40] + bytes([d[40] ^ 1]) + d[41:], "authentication failed"),
    (lambda d: d[:8] + b"\x08" + d[9:], "authentication failed"),
])
def test_envelope_refuses_mangled_bytes(mangle, match):
    data = seal(Kind.OBSERVATION, [b"payload" * 10], seq=1, key=KEY, session_id="s")
    with pytest.raises(EnvelopeError, match=match):
        open_(mangle(data), Kind.OBSERVATION, key=KEY, session_id="s")


def test_envelope_is_bound_to_key_and_session():
    data = seal(Kind.ACTION, [b"a"], seq=1, key=KEY, session_id="s1")
    for key, sid in ((b"j" * 32, "s1"), (KEY, "s2")):
        with pytest.raises(EnvelopeError, match="authentication failed"):
            open_(data, Kind.ACTION, key=key, session_id=sid)


def test_unauthenticated_kinds_catch_corruption():
    data = seal(Kind.KEYS, [b"header", b"key"])
    assert open_(data, Kind.KEYS).parts == [b"header", b"key"]
    with pytest.raises(EnvelopeError, match="checksum"):
        open_(data[:-40] + b"Y" + data[-39:], Kind.KEYS)
    with pytest.raises(EnvelopeError, match="authenticated"):
        seal(Kind.OBSERVATION, [b"x"])


RING = 16


def fake_serialisation(rng: np.random.Generator, tag: str, count: int = RING,
                       params: bytes = b"moduli:0001") -> bytes:
    """Wrapper checksum, structure, a tag, two coefficient arrays, structure between."""
    def array() -> bytes:
        return struct.pack("<Q", count) + rng.integers(1, 2**50, RING, dtype=np.uint64).tobytes()

    return (b"CN" + rng.bytes(4) + b"head" + struct.pack("<Q", 32) + tag.encode() + params
            + array() + b"--between--" + array() + b"--end")


def test_skeletons_pin_structure_free_coefficients_and_bind_the_key_tag():
    rng = np.random.default_rng(0)
    tags = ["a" * 32, "b" * 32, "c" * 32]
    sk = shapes.Skeleton.learn("thing", fake_serialisation(rng, tags[0]),
                               fake_serialisation(rng, tags[1]), ring_dim=RING,
                               tags=(tags[0], tags[1]), checksum=(2, 6))
    assert len(sk.arrays) == 2 and len(sk.tags) == 1
    honest = fake_serialisation(rng, tags[2])
    assert sk.check(honest) == tags[2]
    assert sk.check(honest, tags[2]) == tags[2]
    with pytest.raises(ForeignTag, match="another key"):
        sk.check(honest, tags[0])
    # a length field made huge (what made OpenFHE allocate gigabytes), or another context's
    # moduli: structure differs; a longer or shorter serialisation: length differs
    huge = fake_serialisation(rng, tags[2], count=2**40)
    with pytest.raises(ShapeError, match="structure differs"):
        sk.check(huge)
    with pytest.raises(ShapeError, match="structure differs"):
        sk.check(fake_serialisation(rng, tags[2], params=b"moduli:0002"))
    with pytest.raises(ShapeError, match="bytes, got"):
        sk.check(honest + b"\0")
    with pytest.raises(ShapeError, match="hex digits"):
        sk.check(fake_serialisation(rng, "Z" * 32))


def test_a_skeleton_is_not_learned_from_samples_whose_structure_differs():
    rng = np.random.default_rng(1)
    a = fake_serialisation(rng, "a" * 32, params=b"moduli:0001")
    b = fake_serialisation(rng, "b" * 32, params=b"moduli:0002")
    with pytest.raises(ShapeError, match="differ in structure"):
        shapes.Skeleton.learn("thing", a, b, ring_dim=RING, tags=("a" * 32, "b" * 32),
                              checksum=(2, 6))
