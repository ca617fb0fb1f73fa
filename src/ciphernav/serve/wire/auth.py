"""Session secrets and identities: Ed25519 signatures, X25519 key agreement, HKDF, bearer
tokens and message MACs.

CKKS ciphertexts are malleable (anyone on the path can add to or scale an encrypted action),
so every observation and action body carries an HMAC-SHA256 tag under a key only the drone
and the server know. That key comes from an X25519 exchange at session creation: the drone
sends an ephemeral public value with its evaluation keys, the server answers with its own,
and both derive the MAC key with HKDF over the shared secret and a transcript (a hash of the
exact upload), so a passive eavesdropper learns neither the key nor how to forge a message.

The exchange is authenticated with long-term Ed25519 identities (`serve.wire.identity`): the
drone signs the head of its upload request, which names the SHA-256 of the whole upload
(its X25519 value, evaluation keys, model and digest included), and the server signs its
X25519 value together with that hash, the session id and the drone's name, under its own
identity key, which the drone pinned at enrolment. An active attacker at session creation
can therefore neither substitute keys or an X25519 value towards the server (the drone's
signature fails) nor towards the drone (the server's signature fails); TLS stays available
for confidentiality of the metadata.

Ed25519 (RFC 8032), X25519 (RFC 7748) and HKDF-SHA256 (RFC 5869) come from the
`cryptography` package (constant-time, maintained); only the signed statements, the
derivation's inputs and the labels are ours. Every signature and MAC is domain-separated by a
label naming the wire version (`ciphernav/v2 ...`).
"""

from __future__ import annotations

import hashlib
import hmac
import secrets

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey
from cryptography.hazmat.primitives.asymmetric.x25519 import X25519PrivateKey, X25519PublicKey
from cryptography.hazmat.primitives.kdf.hkdf import HKDF

MAC_BYTES = 32
TOKEN_BYTES = 32
SIGNATURE_BYTES = 64
IDENTITY_KEY_BYTES = 32
_RAW = serialization.Encoding.Raw


def identity_keypair() -> tuple[bytes, bytes]:
    """A fresh long-term Ed25519 (private, public) pair, 32 raw bytes each."""
    private = Ed25519PrivateKey.generate()
    return (private.private_bytes(_RAW, serialization.PrivateFormat.Raw,
                                  serialization.NoEncryption()),
            private.public_key().public_bytes(_RAW, serialization.PublicFormat.Raw))


def identity_public(private: bytes) -> bytes:
    """The Ed25519 public key of a raw 32-byte private key."""
    return (Ed25519PrivateKey.from_private_bytes(private).public_key()
            .public_bytes(_RAW, serialization.PublicFormat.Raw))


def sign(private: bytes, label: bytes, data: bytes) -> bytes:
    """Ed25519 signature of `label`, a zero byte, then `data`."""
    return Ed25519PrivateKey.from_private_bytes(private).sign(label + b"\x00" + data)


def verify_signature(public: bytes, label: bytes, data: bytes, signature: bytes) -> bool:
    """Whether `signature` is `sign(private, label, data)` for the private key of `public`."""
    if len(public) != IDENTITY_KEY_BYTES or len(signature) != SIGNATURE_BYTES:
        return False
    try:
        Ed25519PublicKey.from_public_bytes(public).verify(signature, label + b"\x00" + data)
    except InvalidSignature:
        return False
    return True


def keypair() -> tuple[bytes, bytes]:
    """A fresh ephemeral X25519 (private, public) pair, 32 raw bytes each."""
    private = X25519PrivateKey.generate()
    return (private.private_bytes(_RAW, serialization.PrivateFormat.Raw,
                                  serialization.NoEncryption()),
            private.public_key().public_bytes(_RAW, serialization.PublicFormat.Raw))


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
    return derive_key(shared, transcript, b"ciphernav/v2 session mac " + session_id.encode())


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
