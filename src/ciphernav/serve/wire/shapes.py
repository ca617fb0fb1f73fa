"""Byte shapes: refuse crafted OpenFHE serialisations before OpenFHE's parser sees them.

OpenFHE's binary deserialiser trusts the sizes written in its input: measured here, a
checksum-valid public key or ciphertext with a few header bytes changed made it allocate
over 4 GB and run for minutes. Key uploads come from unauthenticated clients, so the server
must never hand such bytes to OpenFHE.

For fixed parameters every serialisation of a given kind has the same length and the same
bytes wherever the format writes structure (type names, parameters, sizes, levels); only
polynomial coefficients and the key tag vary. A `ByteShape` learns those fixed stretches from
several serialisations the server makes itself with throwaway keys, and accepts a client's
bytes only if they have the same length and match every fixed stretch. Coefficients stay
free (any value parses; a wrong one only gives a wrong result, which the drone detects).

A stretch counts as fixed when it is at least `MIN_RUN` bytes long and equal in all samples,
less its first byte when data precedes it: coefficients are little-endian words below the
modulus, so the byte before a stretch may be a coefficient's top byte with only a few random
bits (measured: a 34-bit modulus's top byte, 2 bits, agreed across four samples and then
refused an honest key). Low bytes carry 8 random bits, so with four samples a chance
agreement at a stretch's end is about 256^-3.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MIN_RUN = 8
SAMPLES = 4


class ShapeError(ValueError):
    """Bytes that do not have the shape of the expected serialisation."""


CHUNK = 1 << 24


def _runs(a: bytes | memoryview, b: bytes | memoryview, offset: int = 0) -> list[tuple[int, int]]:
    """Stretches [start, end) of length >= MIN_RUN where `a` and `b` agree, plus `offset`.

    Works through the bytes in chunks, so learning from gigabyte key serialisations needs
    megabytes of scratch memory, not several copies of the keys.
    """
    out: list[tuple[int, int]] = []
    run_start: int | None = None
    for lo in range(0, len(a), CHUNK):
        hi = min(lo + CHUNK, len(a))
        eq = np.frombuffer(a, np.uint8, hi - lo, lo) == np.frombuffer(b, np.uint8, hi - lo, lo)
        edges = np.diff(eq.astype(np.int8), prepend=np.int8(0), append=np.int8(0))
        starts = (np.flatnonzero(edges == 1) + lo).tolist()
        ends = (np.flatnonzero(edges == -1) + lo).tolist()
        if run_start is not None:
            if starts and starts[0] == lo:
                starts[0] = run_start
            else:  # the run carried over ended exactly at the chunk boundary
                starts.insert(0, run_start)
                ends.insert(0, lo)
            run_start = None
        if ends and ends[-1] == hi and hi < len(a):
            run_start = starts.pop()
            ends.pop()
        for s, e in zip(starts, ends):
            s += s > 0  # the byte after data may be a coefficient's low-entropy top byte
            if e - s >= MIN_RUN:
                out.append((offset + s, offset + e))
    return out


@dataclass(frozen=True)
class ByteShape:
    """Length and fixed stretches (offset, bytes) of one kind of serialisation."""

    kind: str
    length: int
    fixed: tuple[tuple[int, bytes], ...]

    @classmethod
    def learn(cls, kind: str, first: bytes, second: bytes) -> ByteShape:
        """The shape common to two serialisations of the same kind and parameters."""
        if len(first) != len(second):
            raise ShapeError(f"{kind} serialisations differ in length ({len(first)} vs "
                             f"{len(second)}); cannot learn a fixed shape")
        return cls(kind, len(first), tuple((s, bytes(first[s:e]))
                                           for s, e in _runs(first, second)))

    def refine(self, sample: bytes) -> ByteShape:
        """Keep only what `sample` also shares (one more sample: fewer chance agreements)."""
        if len(sample) != self.length:
            raise ShapeError(f"{self.kind} sample of {len(sample)} bytes, expected "
                             f"{self.length}")
        fixed = []
        view = memoryview(sample)
        for off, ref in self.fixed:
            for s, e in _runs(ref, view[off:off + len(ref)], off):
                fixed.append((s, ref[s - off:e - off]))
        return ByteShape(self.kind, self.length, tuple(fixed))

    def check(self, data: bytes) -> None:
        """Raise ShapeError unless `data` has this shape."""
        if len(data) != self.length:
            raise ShapeError(f"a {self.kind} for this model is {self.length} bytes, got "
                             f"{len(data)}")
        view = memoryview(data)
        for off, ref in self.fixed:
            if view[off:off + len(ref)] != ref:
                raise ShapeError(f"this is not a {self.kind} of the model's parameters "
                                 f"(structure differs at byte {off})")
