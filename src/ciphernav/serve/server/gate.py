"""What a request must pass before the server reads its body, and how the body is read.

`Gate.admit` checks a POST or DELETE's signed head (`serve.wire.identity`) from the headers
alone: the wire version, an enrolled drone, a time inside the clock window, a nonce not seen
inside that window, the drone's Ed25519 signature over method, path, body length, time,
nonce and body hash, and the drone's request rate (a token bucket). A request failing any of
these is refused before a byte of its body is read: 426 (old client), 401 (unsigned, stale,
replayed, bad signature), 403 (not enrolled), 429 (rate). `claim` (the fleet's key store)
makes the nonce memory fleet-wide: a head seen by any replica is refused by every other.

`read_body` then streams the body in the chunks the transport delivers, never allocating from
the declared Content-Length: it refuses a missing length (411) or one over the endpoint's cap
(413) at once, reserves the declared bytes against the global and per-drone bytes-in-flight
caps (429 when they would be exceeded: a reservation is a number, not memory), and refuses a
sender that falls silent for `read_idle_seconds` or is slower than
`min_upload_bytes_per_second` after a grace period (408). A client that disconnects
mid-upload raises `ClientGone`; the app logs one line and everything read is freed with the
request. The body must have exactly the declared length and the SHA-256 the signed head
named, so the signature covers the whole body. Key uploads also take one of
`max_concurrent_uploads` slots, at most one per drone (429 otherwise).
"""

from __future__ import annotations

import asyncio
import collections
import hashlib
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from dataclasses import dataclass

from starlette.requests import ClientDisconnect, Request

from ciphernav.config import ServerConfig
from ciphernav.serve.wire import identity
from ciphernav.serve.wire.envelope import VERSION
from ciphernav.serve.wire.errors import ServeError

#: seconds a slow upload may take beyond `length / min_upload_bytes_per_second`
UPLOAD_GRACE_SECONDS = 10.0


class ClientGone(Exception):
    """The client disconnected before its body was complete."""


@dataclass(frozen=True)
class Admission:
    """A request whose signed head passed: who sent it and what body it promised."""

    drone: str
    nonce: str
    length: int
    body_sha256: str


@dataclass
class _Bucket:
    tokens: float
    stamp: float


class Gate:
    """Signed-head checks, request rates, bytes in flight and upload slots, per drone."""

    def __init__(self, allow: identity.AllowList, config: ServerConfig,
                 wall: Callable[[], float] = time.time,
                 clock: Callable[[], float] = time.monotonic,
                 claim: Callable[[str, str], None] | None = None) -> None:
        self.allow = allow
        self.claim = claim
        self.config = config
        self.wall = wall
        self.clock = clock
        self._lock = threading.Lock()
        self._nonces: collections.OrderedDict[tuple[str, str], float] = \
            collections.OrderedDict()
        self._buckets: dict[str, _Bucket] = {}
        self._inflight = 0
        self._inflight_by: collections.Counter[str] = collections.Counter()
        self._uploads: set[str] = set()

    # -- the signed head ------------------------------------------------------------------
    def admit(self, request: Request) -> Admission:
        """The admission of `request`'s signed head, or a ServeError naming what failed."""
        h = request.headers
        wire = h.get(identity.WIRE_HEADER)
        if wire != str(VERSION):
            raise ServeError(426, "wire_version", f"this server speaks ciphernav wire version "
                             f"{VERSION} (enrolled drones, signed requests); the client sent "
                             f"{'no version (version 1)' if wire is None else repr(wire)}: "
                             "update the drone software and enrol the drone")
        missing = [k for k in identity.SIGNED_HEADERS if not h.get(k)]
        if missing:
            raise ServeError(401, "unsigned_request", f"request head lacks {missing}; every "
                             "POST and DELETE is signed by an enrolled drone")
        name = h[identity.DRONE_HEADER]
        public = self.allow.drones.get(name)
        if public is None:
            raise ServeError(403, "not_enrolled", f"drone {name[:64]!r} is not enrolled on this "
                             "server; enrol it with `ciphernav enroll --name NAME --drones "
                             "FILE --out DIR` and restart the server")
        length = self._length(request)
        nonce = self._fresh(h[identity.TIME_HEADER], h[identity.NONCE_HEADER], name)
        if not identity.HEX64.fullmatch(h[identity.BODY_HEADER]):
            raise ServeError(401, "unsigned_request", "the body hash must be 64 hex digits")
        if not identity.verify_request(public, request.method, request.url.path, length,
                                       dict(h)):
            raise ServeError(401, "bad_signature", f"the request head is not signed by drone "
                             f"{name!r}'s enrolled key (forged, altered, or another drone's)")
        self._remember(name, nonce)
        self._rate(name)
        return Admission(name, nonce, length, h[identity.BODY_HEADER])

    @staticmethod
    def _length(request: Request) -> int:
        declared = request.headers.get("content-length")
        if declared is None and request.method == "DELETE":
            return 0
        if declared is None:
            raise ServeError(411, "length_required", "send a Content-Length (chunked bodies "
                             "are not accepted)")
        if not declared.isdigit():
            raise ServeError(400, "bad_length", "Content-Length is not a number")
        return int(declared)

    def _fresh(self, stamp: str, nonce: str, name: str) -> str:
        window = self.config.clock_skew_seconds
        try:
            t = float(stamp)
        except ValueError:
            t = math.nan
        if not abs(self.wall() - t) <= window:
            raise ServeError(401, "stale_request", f"request time {stamp[:32]!r} is not within "
                             f"{window:.0f} s of the server's clock (replayed, or a clock "
                             "to set right)")
        if not identity.NONCE.fullmatch(nonce):
            raise ServeError(401, "unsigned_request", "the nonce must be 32 hex digits")
        with self._lock:
            if (name, nonce) in self._nonces:
                raise ServeError(401, "replayed_request", "this request head was seen before "
                                 "(replayed); sign every request afresh")
        return nonce

    def _remember(self, name: str, nonce: str) -> None:
        """Record a verified head's nonce; refuse it if another request got there first."""
        now = self.wall()
        with self._lock:
            if (name, nonce) in self._nonces:
                raise ServeError(401, "replayed_request", "this request head was seen before "
                                 "(replayed); sign every request afresh")
            self._nonces[(name, nonce)] = now
            horizon = now - 2 * self.config.clock_skew_seconds
            while self._nonces and next(iter(self._nonces.values())) < horizon:
                self._nonces.popitem(last=False)
        if self.claim is not None:
            self.claim(name, nonce)

    def _rate(self, name: str) -> None:
        rate, burst = self.config.drone_requests_per_second, self.config.drone_request_burst
        now = self.clock()
        with self._lock:
            b = self._buckets.setdefault(name, _Bucket(float(burst), now))
            b.tokens = min(float(burst), b.tokens + (now - b.stamp) * rate)
            b.stamp = now
            if b.tokens < 1.0:
                raise ServeError(429, "rate_limited", f"drone {name!r} exceeds "
                                 f"{rate:g} requests per second; slow down")
            b.tokens -= 1.0

    # -- bytes in flight and upload slots -------------------------------------------------
    @asynccontextmanager
    async def inflight(self, drone: str, length: int) -> AsyncIterator[None]:
        """Hold `length` bytes of the global and the drone's in-flight budgets."""
        cfg = self.config
        with self._lock:
            if self._inflight_by[drone] + length > cfg.max_inflight_bytes_per_drone:
                raise ServeError(429, "drone_busy", f"drone {drone!r} already has "
                                 f"{self._inflight_by[drone]} bytes in flight; this "
                                 f"{length}-byte body would pass its cap of "
                                 f"{cfg.max_inflight_bytes_per_drone}")
            if self._inflight + length > cfg.max_inflight_bytes:
                raise ServeError(429, "server_busy", f"{self._inflight} bytes are in flight; "
                                 f"this {length}-byte body would pass the server's cap of "
                                 f"{cfg.max_inflight_bytes}; retry later")
            self._inflight += length
            self._inflight_by[drone] += length
        try:
            yield
        finally:
            with self._lock:
                self._inflight -= length
                self._inflight_by[drone] -= length
                if not self._inflight_by[drone]:
                    del self._inflight_by[drone]

    @asynccontextmanager
    async def upload_slot(self, drone: str) -> AsyncIterator[None]:
        """One of the concurrent key-upload slots, at most one per drone."""
        with self._lock:
            if drone in self._uploads:
                raise ServeError(429, "upload_in_progress", f"drone {drone!r} is already "
                                 "uploading keys; one upload per drone at a time")
            if len(self._uploads) >= self.config.max_concurrent_uploads:
                raise ServeError(429, "too_many_uploads", f"{len(self._uploads)} key uploads "
                                 "are in progress, the server's cap; retry later")
            self._uploads.add(drone)
        try:
            yield
        finally:
            with self._lock:
                self._uploads.discard(drone)

    def inflight_bytes(self) -> int:
        """Bytes reserved by bodies being read or processed now."""
        with self._lock:
            return self._inflight


def check_length(admission: Admission, limit: int) -> None:
    """Refuse a body over `limit` bytes (413) before reading it."""
    if admission.length > limit:
        raise ServeError(413, "body_too_large", f"body of {admission.length} bytes exceeds the "
                         f"limit of {limit} bytes for this endpoint")


async def read_body(request: Request, admission: Admission, config: ServerConfig) -> bytearray:
    """The body, streamed in chunks with the idle and rate limits; it must have the declared
    length and the SHA-256 the signed head named."""
    length = admission.length
    deadline = time.monotonic() + UPLOAD_GRACE_SECONDS + length / config.min_upload_bytes_per_second
    buf, digest = bytearray(), hashlib.sha256()
    chunks = request.stream().__aiter__()
    while True:
        wait = min(config.read_idle_seconds, deadline - time.monotonic())
        try:
            chunk = await asyncio.wait_for(chunks.__anext__(), timeout=max(wait, 0.0))
        except StopAsyncIteration:
            break
        except asyncio.TimeoutError:
            raise ServeError(408, "slow_upload", f"the body stalled or arrived slower than "
                             f"{config.min_upload_bytes_per_second:g} bytes/s after "
                             f"{len(buf)} of {length} bytes; send it faster") from None
        except ClientDisconnect:
            raise ClientGone(f"client disconnected after {len(buf)} of {length} bytes") from None
        if len(buf) + len(chunk) > length:
            raise ServeError(400, "bad_length", f"body is longer than its Content-Length "
                             f"({length})")
        buf += chunk
        digest.update(chunk)
    if len(buf) != length:
        raise ServeError(400, "bad_length", f"body of {len(buf)} bytes, Content-Length said "
                         f"{length}")
    if digest.hexdigest() != admission.body_sha256:
        raise ServeError(400, "body_mismatch", "the body's SHA-256 is not the one the signed "
                         "request head names (altered in transit)")
    return buf
