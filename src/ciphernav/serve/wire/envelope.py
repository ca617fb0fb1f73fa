"""The wire envelope around every binary body (key upload, observation, action, Program).

Layout, little-endian::

    0   4   magic  b"CNAV"
    4   1   version (2: enrolled drones, signed requests; 1 is refused)
    5   1   kind   (KEYS=1 drone->server, OBSERVATION=2 drone->server, ACTION=3
                    server->drone, PROGRAM=4 server->drone)
    6   2   n      number of parts (<= MAX_PARTS)
    8   8   seq    sequence number (observations: strictly increasing per session; the action
                   answering one carries the same seq)
    16  4n  part lengths (u32 each)
    ..      the parts, back to back
    -32 32  tag    HMAC-SHA256 under the session key (OBSERVATION, ACTION), or the plain
                   SHA-256 of everything before it (KEYS, PROGRAM: no key exists yet, so this
                   only catches truncation and corruption, not forgery)

A message is parsed completely (header, every length, exact total size, tag) before any part
reaches OpenFHE, so truncated, padded, corrupted or foreign bodies are refused cheaply. Parts
are views into the body, not copies (key uploads are gigabytes).
Ciphertext and key parts are `ciphernav.fhe.backend` serialisations (their own magic, kind,
length and checksum inside).
"""

from __future__ import annotations

import enum
import hashlib
import struct
from collections.abc import Iterator
from dataclasses import dataclass

from ciphernav.serve.wire import auth

MAGIC = b"CNAV"
VERSION = 2
MAX_PARTS = 4096
_HEAD = struct.Struct("<4sBBHQ")
TAG_BYTES = 32


class Kind(enum.IntEnum):
    """What a message carries, and in which direction."""

    KEYS = 1
    OBSERVATION = 2
    ACTION = 3
    PROGRAM = 4


_AUTHENTICATED = (Kind.OBSERVATION, Kind.ACTION)


class EnvelopeError(ValueError):
    """Bytes that are not a well-formed, authentic envelope of the expected kind."""


@dataclass(frozen=True)
class Message:
    """A parsed envelope."""

    kind: Kind
    seq: int
    parts: list[memoryview]


def _label(kind: Kind, session_id: str) -> bytes:
    return b"ciphernav/v2 " + kind.name.encode() + b" " + session_id.encode()


def seal_stream(kind: Kind, parts: list[bytes], *, seq: int = 0, key: bytes | None = None,
                session_id: str = "") -> tuple[int, Iterator[bytes]]:
    """An envelope as (total length, its pieces in order), never joined into one buffer.

    Key uploads are gigabytes: streaming them saves the drone a full copy. The tag is computed
    while the pieces go out and comes last. Observations and actions need the session key.
    """
    if len(parts) > MAX_PARTS:
        raise EnvelopeError(f"{len(parts)} parts exceed the limit of {MAX_PARTS}")
    if (kind in _AUTHENTICATED) != (key is not None):
        raise EnvelopeError(f"{kind.name} messages are {'' if key is None else 'not '}"
                            "authenticated with a session key")
    lengths = [len(p) for p in parts]
    if any(n >= 2**32 for n in lengths):
        raise EnvelopeError("a part exceeds 4 GiB")
    head = (_HEAD.pack(MAGIC, VERSION, kind, len(parts), seq)
            + struct.pack(f"<{len(parts)}I", *lengths))

    def pieces() -> Iterator[bytes]:
        h = hashlib.sha256() if key is None else auth.mac_hasher(key, _label(kind, session_id))
        for piece in (head, *parts):
            h.update(piece)
            yield piece
        yield h.digest()

    return len(head) + sum(lengths) + TAG_BYTES, pieces()


def seal(kind: Kind, parts: list[bytes], *, seq: int = 0, key: bytes | None = None,
         session_id: str = "") -> bytes:
    """Serialise `parts` into one envelope; observations and actions need the session key."""
    return b"".join(seal_stream(kind, parts, seq=seq, key=key, session_id=session_id)[1])


def peek(data: bytes) -> tuple[Kind, int]:
    """The kind and seq of an envelope, from its header only (no tag check)."""
    if len(data) < _HEAD.size + TAG_BYTES:
        raise EnvelopeError(f"body of {len(data)} bytes is too short for a ciphernav envelope")
    magic, version, kind, _, seq = _HEAD.unpack_from(data)
    if magic != MAGIC:
        raise EnvelopeError("not a ciphernav envelope (bad magic)")
    if version != VERSION:
        raise EnvelopeError(f"envelope version {version} is not supported: this side speaks "
                            f"wire version {VERSION} only; update the "
                            f"{'drone' if version < VERSION else 'server'} software")
    try:
        return Kind(kind), seq
    except ValueError:
        raise EnvelopeError(f"unknown envelope kind {kind}") from None


def open_(data: bytes, expected: Kind, *, key: bytes | None = None, session_id: str = "",
          max_parts: int = MAX_PARTS) -> Message:
    """Parse and authenticate an envelope of kind `expected`; raise EnvelopeError otherwise."""
    kind, seq = peek(data)
    if kind != expected:
        raise EnvelopeError(f"expected a {expected.name} message, got {kind.name}")
    n = _HEAD.unpack_from(data)[3]
    if n > max_parts:
        raise EnvelopeError(f"{n} parts exceed the limit of {max_parts}")
    start = _HEAD.size + 4 * n
    if len(data) < start + TAG_BYTES:
        raise EnvelopeError("truncated envelope (part table incomplete)")
    lengths = struct.unpack_from(f"<{n}I", data, _HEAD.size)
    end = start + sum(lengths)
    if len(data) != end + TAG_BYTES:
        raise EnvelopeError(f"envelope declares {end + TAG_BYTES} bytes, body has {len(data)} "
                            "(truncated or padded)")
    view = memoryview(data)
    body, tag = view[:end], view[end:]
    if expected in _AUTHENTICATED:
        if key is None:
            raise EnvelopeError(f"{expected.name} messages need the session key to verify")
        if not auth.verify(key, _label(expected, session_id), body, tag):
            raise EnvelopeError("message authentication failed (tampered, or another "
                                "session's key)")
    elif hashlib.sha256(body).digest() != bytes(tag):
        raise EnvelopeError("envelope checksum mismatch (corrupted in transit)")
    parts, pos = [], start
    for length in lengths:
        parts.append(view[pos:pos + length])
        pos += length
    return Message(kind, seq, parts)
