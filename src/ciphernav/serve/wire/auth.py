"""Session secrets: X25519 key agreement, HKDF, bearer tokens and message MACs.

CKKS ciphertexts are malleable (anyone on the path can add to or scale an encrypted action),
so every observation and action body carries an HMAC-SHA256 tag under a key only the drone
and the server know. That key comes from an X25519 exchange at session creation: the drone
sends an ephemeral public value with its evaluation keys, the server answers with its own,
and both derive the MAC key with HKDF over the shared secret and a transcript (a hash of the
exact upload), so a passive eavesdropper learns neither the key nor how to forge a message.

Threat model, honestly: without TLS, an *active* attacker present at session creation can
run the exchange with each side and substitute its own evaluation keys; the MAC then protects
only against attackers who arrive later. Run the server behind TLS (`uvicorn
--ssl-keyfile/--ssl-certfile`, `ciphernav serve --tls-key/--tls-cert`) to close that gap.
X25519 here is the RFC 7748 ladder in pure Python (no extra dependency); Python integers are
not constant-time, which matters only against an attacker timing the server's one ladder
per session on the same machine.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

_P = 2**255 - 19
_A24 = 121665
MAC_BYTES = 32
TOKEN_BYTES = 32


def _decode_scalar(k: bytes) -> int:
    b = bytearray(k)
    b[0] &= 248
    b[31] &= 127
    b[31] |= 64
    return int.from_bytes(b, "little")


def _cswap(swap: int, a: int, b: int) -> tuple[int, int]:
    return (b, a) if swap else (a, b)


def x25519(scalar: bytes, u: bytes) -> bytes:
    """RFC 7748 X25519: the Montgomery ladder on Curve25519."""
    if len(scalar) != 32 or len(u) != 32:
        raise ValueError("X25519 takes a 32-byte scalar and a 32-byte point")
    k = _decode_scalar(scalar)
    ub = bytearray(u)
    ub[31] &= 127
    x1 = int.from_bytes(ub, "little") % _P
    x2, z2, x3, z3, swap = 1, 0, x1, 1, 0
    for t in reversed(range(255)):
        bit = (k >> t) & 1
        swap ^= bit
        x2, x3 = _cswap(swap, x2, x3)
        z2, z3 = _cswap(swap, z2, z3)
        swap = bit
        a, b = (x2 + z2) % _P, (x2 - z2) % _P
        aa, bb = a * a % _P, b * b % _P
        e = (aa - bb) % _P
        c, d = (x3 + z3) % _P, (x3 - z3) % _P
        da, cb = d * a % _P, c * b % _P
        x3 = (da + cb) ** 2 % _P
        z3 = x1 * (da - cb) ** 2 % _P
        x2 = aa * bb % _P
        z2 = e * (aa + _A24 * e) % _P
    x2, x3 = _cswap(swap, x2, x3)
    z2, z3 = _cswap(swap, z2, z3)
    return (x2 * pow(z2, _P - 2, _P) % _P).to_bytes(32, "little")


_BASE = (9).to_bytes(32, "little")


def keypair() -> tuple[bytes, bytes]:
    """A fresh ephemeral X25519 (private, public) pair."""
    private = secrets.token_bytes(32)
    return private, x25519(private, _BASE)


def shared_secret(private: bytes, peer_public: bytes) -> bytes:
    """The X25519 shared secret; refuses the all-zero result of a small-order peer value."""
    out = x25519(private, peer_public)
    if not any(out):
        raise ValueError("peer X25519 value has small order (all-zero shared secret)")
    return out


def hkdf(secret: bytes, salt: bytes, info: bytes, length: int = 32) -> bytes:
    """HKDF-SHA256 (RFC 5869)."""
    prk = hmac.new(salt, secret, hashlib.sha256).digest()
    out, block = b"", b""
    for i in range(1, -(-length // 32) + 1):
        block = hmac.new(prk, block + info + bytes([i]), hashlib.sha256).digest()
        out += block
    return out[:length]


def session_mac_key(shared: bytes, transcript: bytes, session_id: str) -> bytes:
    """The session's MAC key: bound to the shared secret, the upload's hash and the session."""
    return hkdf(shared, transcript, b"ciphernav/v1 session mac " + session_id.encode())


def new_token() -> str:
    """A bearer token (URL-safe, 256 bits)."""
    return secrets.token_urlsafe(TOKEN_BYTES)


def token_digest(token: str) -> bytes:
    """What the server stores instead of the token itself."""
    return hashlib.sha256(token.encode()).digest()


def mac_hasher(key: bytes, label: bytes) -> hmac.HMAC:
    """An HMAC-SHA256 under `key`, domain-separated by `label`, to feed incrementally."""
    return hmac.new(key, label + b"\x00", hashlib.sha256)


def mac(key: bytes, label: bytes, data: bytes | memoryview) -> bytes:
    """HMAC-SHA256 of `data` under `key`, domain-separated by `label`."""
    h = mac_hasher(key, label)
    h.update(data)
    return h.digest()


def verify(key: bytes, label: bytes, data: bytes | memoryview, tag: bytes | memoryview) -> bool:
    """Constant-time check of a tag made by `mac`."""
    return hmac.compare_digest(mac(key, label, data), tag)
