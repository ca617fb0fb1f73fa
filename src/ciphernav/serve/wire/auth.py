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
X25519 (RFC 7748) and HKDF-SHA256 (RFC 5869) come from the `cryptography` package
(constant-time, maintained); only the derivation's inputs and labels are ours.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

MAC_BYTES = 32
TOKEN_BYTES = 32


def keypair() -> tuple[bytes, bytes]:
    """A fresh ephemeral X25519 (private, public) pair, 32 raw bytes each."""
    private = X25519PrivateKey.generate()
    raw = serialization.Encoding.Raw
    return (private.private_bytes(raw, serialization.PrivateFormat.Raw,
                                  serialization.NoEncryption()),
            private.public_key().public_bytes(raw, serialization.PublicFormat.Raw))


def shared_secret(private: bytes, peer_public: bytes) -> bytes:
    """The X25519 shared secret; refuses a malformed peer value and the all-zero result of a
    small-order one."""
    if len(private) != 32 or len(peer_public) != 32:
        raise ValueError("X25519 takes a 32-byte private key and a 32-byte peer value")
    try:
        return X25519PrivateKey.from_private_bytes(private).exchange(
            X25519PublicKey.from_public_bytes(peer_public))
    except ValueError as exc:  # cryptography refuses the all-zero shared secret
        raise ValueError(f"peer X25519 value has small order (all-zero shared secret): "
                         f"{exc}") from None


def derive_key(secret: bytes, salt: bytes, info: bytes, length: int = 32) -> bytes:
    """HKDF-SHA256 (RFC 5869), the `cryptography` package's."""
    return HKDF(algorithm=hashes.SHA256(), length=length, salt=salt, info=info).derive(secret)


def session_mac_key(shared: bytes, transcript: bytes, session_id: str) -> bytes:
    """The session's MAC key: bound to the shared secret, the upload's hash and the session."""
    return derive_key(shared, transcript, b"ciphernav/v1 session mac " + session_id.encode())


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
