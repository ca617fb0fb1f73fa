"""Byte skeletons: refuse crafted OpenFHE serialisations before OpenFHE's parser sees them.

OpenFHE's binary deserialiser (cereal's portable binary archive) trusts the sizes and types
written in its input: measured here, a checksum-valid public key or ciphertext with a few
header bytes changed made it allocate over 4 GB and run for minutes, and rotation keys made
for another context (same ring, fewer moduli), re-tagged, parsed fine and then crashed the
server in its first rotation. Key uploads and observations come from the network, so the
server never hands OpenFHE bytes that are not structurally its own.

For fixed parameters, every serialisation of one kind (public key, relinearisation keys,
rotation keys, an input ciphertext) is the same bytes except in three places: the
polynomial coefficients, the key tag, and the checksum of ciphernav's wrapper. Everything
else -- type names, version fields, ring dimension, moduli, tower and digit counts, the count
of keys and their automorphism indices, every length field -- is fixed by the parameters and
the rotation set. A `Skeleton`, learned at start-up from two serialisations the server makes
itself with throwaway keys, records:

- the total length;
- the coefficient arrays: each is a u64 count equal to the ring dimension followed by that many
  u64 words, found where the two samples differ in the array's first and last word and in at
  least `ARRAY_DIFFER` of its words (two honest arrays of uniform coefficients differ in
  essentially every word; structure is equal in both samples);
- the key-tag strings (OpenFHE's 32 hex digits), wherever the sample's own tag occurs;
- the wrapper's checksum span;
- and every other byte, pinned exactly.

Learning fails loudly if any byte outside those spans differs between the samples (the
structure would then not be a function of the parameters, and no exact check is possible).
`check` accepts bytes only with the exact length, every pinned byte equal, and the expected
key tag in every tag span: the length fields, counts, ring and moduli OpenFHE will read are
therefore exactly the server's own, so no length field can make it allocate more than the
model's own keys need, and keys of another context are refused. Coefficient words stay free
(any value parses; a wrong one only gives a wrong result, which the drone detects).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

import numpy as np

#: share of words in which two honest samples of one coefficient array must differ
ARRAY_DIFFER = 0.9
TAG_LENGTH = 32
_HEX_TAG = re.compile(rb"[0-9a-f]{32}")


class ShapeError(ValueError):
    """Bytes that do not have the structure of the expected serialisation."""


class ForeignTag(ShapeError):
    """Bytes of the right structure under another key (their key tag is not the expected)."""


def _arrays(first: bytes, second: bytes, ring_dim: int) -> list[int]:
    """Start offsets of the coefficient arrays: a u64 `ring_dim` count, then its words,
    differing between the two samples."""
    head, span = struct.pack("<Q", ring_dim), 8 * ring_dim
    found: list[int] = []
    pos = 0
    while (p := first.find(head, pos)) >= 0:
        start = p + 8
        if start + span <= len(first):
            a = np.frombuffer(first, "<u8", ring_dim, start)
            b = np.frombuffer(second, "<u8", ring_dim, start)
            if a[0] != b[0] and a[-1] != b[-1] and np.mean(a != b) >= ARRAY_DIFFER:
                found.append(start)
                pos = start + span
                continue
        pos = p + 1
    return found


def _occurrences(data: bytes, needle: bytes) -> list[int]:
    out, pos = [], 0
    while (p := data.find(needle, pos)) >= 0:
        out.append(p)
        pos = p + len(needle)
    return out


@dataclass(frozen=True)
class Skeleton:
    """The fixed structure of one kind of serialisation for one model's parameters."""

    kind: str
    length: int
    ring_dim: int
    #: (offset, bytes) every upload must match exactly
    pinned: tuple[tuple[int, bytes], ...]
    #: offsets of the key-tag strings (TAG_LENGTH bytes each)
    tags: tuple[int, ...]
    #: offsets of the coefficient arrays (8 * ring_dim bytes each)
    arrays: tuple[int, ...]

    @classmethod
    def learn(cls, kind: str, first: bytes, second: bytes, *, ring_dim: int,
              tags: tuple[str, str], checksum: tuple[int, int]) -> Skeleton:
        """The skeleton common to two serialisations of `kind` with keys tagged `tags`."""
        if len(first) != len(second):
            raise ShapeError(f"{kind} serialisations differ in length ({len(first)} vs "
                             f"{len(second)}); their structure is not fixed by the parameters")
        arrays = _arrays(first, second, ring_dim)
        tag_at = _occurrences(first, tags[0].encode())
        if any(second[t:t + TAG_LENGTH] != tags[1].encode() for t in tag_at):
            raise ShapeError(f"{kind}: the key tag is not at the same places in both samples")
        free = sorted([(a, a + 8 * ring_dim) for a in arrays]
                      + [(t, t + TAG_LENGTH) for t in tag_at] + [checksum])
        pinned, pos = [], 0
        for s, e in free:
            if s < pos:
                raise ShapeError(f"{kind}: coefficient arrays, tags or checksum overlap at "
                                 f"byte {s}")
            if first[pos:s] != second[pos:s]:
                raise ShapeError(f"{kind}: the samples differ in structure between bytes {pos} "
                                 f"and {s}; no exact skeleton can be learned")
            if s > pos:
                pinned.append((pos, first[pos:s]))
            pos = e
        if first[pos:] != second[pos:]:
            raise ShapeError(f"{kind}: the samples differ in structure after byte {pos}")
        if pos < len(first):
            pinned.append((pos, first[pos:]))
        return cls(kind, len(first), ring_dim, tuple(pinned), tuple(tag_at), tuple(arrays))

    @property
    def pinned_bytes(self) -> int:
        """How many bytes every upload must match exactly."""
        return sum(len(ref) for _, ref in self.pinned)

    def check(self, data: bytes | memoryview, tag: str | None = None) -> str:
        """Raise ShapeError unless `data` has this skeleton; return the key tag it carries.

        With `tag`, every tag span must hold exactly that tag (the session's public key's);
        without, all tag spans must agree on one tag of 32 hex digits.
        """
        if len(data) != self.length:
            raise ShapeError(f"a {self.kind} for this model is {self.length} bytes, got "
                             f"{len(data)}")
        view = memoryview(data)
        for off, ref in self.pinned:
            if view[off:off + len(ref)] != ref:
                raise ShapeError(f"this is not a {self.kind} of the model's parameters "
                                 f"(structure differs at or after byte {off}: length field, "
                                 "count, ring or moduli of another context, or corruption)")
        found = {bytes(view[t:t + TAG_LENGTH]) for t in self.tags}
        if len(found) > 1:
            raise ShapeError(f"this {self.kind} carries {len(found)} different key tags")
        if tag is not None and found and found != {tag.encode()}:
            raise ForeignTag(f"this {self.kind} is under another key (tag "
                             f"{found.pop()[:TAG_LENGTH].decode(errors='replace')!r}, expected "
                             f"{tag!r})")
        got = found.pop() if found else b""
        if self.tags and not _HEX_TAG.fullmatch(got):
            raise ShapeError(f"this {self.kind}'s key tag is not 32 hex digits")
        return got.decode()
