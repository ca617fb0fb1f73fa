"""Live sessions: one drone's evaluation keys, MAC key and token, bound to one model.

A session is created from a KEYS envelope with five parts: a JSON header (model name, the
model's digest, the drone's X25519 public value), the crypto context, the public key, the
relinearisation keys and the rotation keys (bootstrapping keys included). There is no part
for a secret key; the context must equal the model's byte for byte, and every key and
ciphertext must have the model's exact byte skeleton (`serve.wire.shapes`: lengths, counts,
ring, moduli and key tag) before OpenFHE parses it.

Each session belongs to the enrolled drone whose signed request opened it
(`serve.server.gate`); only that drone may use or delete it, and the caps hold per drone
(live sessions, key bytes) as well as in all. `precheck` applies the caps from the declared
body length before the body is read. A session's idle clock is reset only by an observation
whose MAC verifies, so junk sent with a stolen token does not keep a session alive.

Keys are bound to the session by their OpenFHE key tag: the upload must carry the public
key's tag only, no live session may share it, and every observation is checked to be
encrypted under it, so one session's keys never evaluate another's ciphertexts. All OpenFHE
work (key loading, evaluation, removal) runs under one lock, because the evaluation keys live
in process-global maps that `KeyCache` rebuilds on every change.
"""

from __future__ import annotations

import collections
import hmac
import json
import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ciphernav.config import ServerConfig
from ciphernav.fhe import backend, execute
from ciphernav.serve.server.gate import Admission
from ciphernav.serve.server.keycache import KeyCache, KeyTagInUse, KeyUploadError
from ciphernav.serve.server.models import Model
from ciphernav.serve.wire import auth, identity
from ciphernav.serve.wire.envelope import EnvelopeError, Kind, open_, seal
from ciphernav.serve.wire.errors import ServeError
from ciphernav.serve.wire.shapes import ForeignTag, ShapeError

UPLOAD_PARTS = ("header", "context", "public_key", "eval_mult_keys", "rotation_keys")
_TOMBSTONES = 4096


@dataclass
class Session:
    """Server-side state of one drone session (no secret key: the server never has one)."""

    id: str
    drone: str
    model: Model
    token_digest: bytes
    mac_key: bytes
    key_tag: str
    key_bytes: int
    last_used: float
    zero: Any  # exact zero under the session's public key: `execute.run` re-homes inputs on it
    last_seq: int = 0
    steps: int = 0
    alive: bool = True


def _parse_header(raw: memoryview) -> dict[str, Any]:
    try:
        header = json.loads(bytes(raw).decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ServeError(400, "bad_header", f"session header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise ServeError(400, "bad_header", "session header must be a JSON object")
    allowed = {"model", "digest", "x25519"}
    extra = sorted(set(header) - allowed)
    if extra:
        raise ServeError(400, "bad_header", f"unknown session header field(s) {extra}; the "
                         f"header takes {sorted(allowed)} (there is no field for a secret key)")
    for key in allowed:
        if not isinstance(header.get(key), str):
            raise ServeError(400, "bad_header", f"session header needs a string {key!r}")
    return header


def _x25519_of(header: dict[str, Any]) -> bytes:
    try:
        peer = bytes.fromhex(header["x25519"])
    except ValueError:
        peer = b""
    if len(peer) != 32:
        raise ServeError(400, "bad_header", "x25519 must be 32 bytes in hex")
    return peer


def _check_key_parts(model: Model, pk_raw: memoryview, mult_raw: memoryview,
                     rot_raw: memoryview) -> str:
    """Every key part against the model's skeleton; the one key tag they all carry."""
    shapes = model.shapes
    try:
        tag = shapes["public_key"].check(pk_raw)
    except ShapeError as exc:
        raise ServeError(400, "bad_public_key", f"public key part: {exc}") from exc
    for part, raw in (("eval_mult_keys", mult_raw), ("rotation_keys", rot_raw)):
        try:
            shapes[part].check(raw, tag)
        except ForeignTag as exc:
            raise ServeError(400, "bad_eval_keys", f"{part} part: these keys belong to another "
                             f"key pair than the upload's public key ({exc})") from exc
        except ShapeError as exc:
            raise ServeError(400, "bad_eval_keys", f"{part} part: {exc}") from exc
    return tag


class SessionStore:
    """Creates, authorises, runs, expires and deletes sessions under the server's caps."""

    def __init__(self, models: dict[str, Model], config: ServerConfig,
                 server: identity.ServerIdentity,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.models = models
        self.config = config
        self.server = server
        self.clock = clock
        self._sessions: dict[str, Session] = {}
        self._gone: collections.OrderedDict[str, str] = collections.OrderedDict()
        self._table = threading.Lock()
        self._fhe = threading.Lock()
        self._keys = KeyCache()

    # -- bookkeeping ----------------------------------------------------------------------
    def _bury(self, sid: str, why: str) -> None:
        self._gone[sid] = why
        while len(self._gone) > _TOMBSTONES:
            self._gone.popitem(last=False)

    def live(self) -> int:
        """Number of live sessions."""
        with self._table:
            return len(self._sessions)

    def reap(self) -> list[str]:
        """Expire sessions idle for longer than the configured time; return their ids."""
        now = self.clock()
        with self._table:
            old = [s for s in self._sessions.values()
                   if now - s.last_used > self.config.session_idle_seconds]
            for s in old:
                del self._sessions[s.id]
                s.alive = False
                self._bury(s.id, "expired")
        for s in old:
            with self._fhe:
                self._keys.remove(s.key_tag)
        return [s.id for s in old]

    def health(self) -> dict[str, Any]:
        """Fields this store adds to /healthz (none: the single process says it all)."""
        return {}

    def nonce_claim(self) -> Callable[[str, str], None] | None:
        """Where the gate notes signed heads beyond its own memory (none: one process)."""
        return None

    async def ensure(self, sid: str) -> None:
        """Make session `sid` usable in this process (every live session already is)."""

    # -- create ---------------------------------------------------------------------------
    def precheck(self, drone: str, length: int) -> None:
        """Refuse (429) a session the caps cannot take, from the declared body length alone."""
        cfg = self.config
        self.reap()
        with self._table:
            live = list(self._sessions.values())
        mine = [s for s in live if s.drone == drone]
        if len(live) >= cfg.max_sessions:
            raise ServeError(429, "too_many_sessions", f"{len(live)} sessions are live, the "
                             "server's cap; retry after one ends")
        if len(mine) >= cfg.max_sessions_per_drone:
            raise ServeError(429, "too_many_sessions", f"drone {drone!r} has {len(mine)} live "
                             f"sessions, its cap; delete one first")
        if sum(s.key_bytes for s in mine) + length > cfg.max_key_bytes_per_drone:
            raise ServeError(429, "key_memory_full", f"drone {drone!r} would hold more than "
                             f"its cap of {cfg.max_key_bytes_per_drone} key bytes")
        if sum(s.key_bytes for s in live) + length > cfg.max_total_key_bytes:
            raise ServeError(429, "key_memory_full", f"holding {length} more key bytes would "
                             f"exceed the server's cap of {cfg.max_total_key_bytes}")

    def create(self, body: bytes | bytearray, admission: Admission) -> dict[str, Any]:
        """A new session from a KEYS envelope the gate admitted; the creation response."""
        self.precheck(admission.drone, len(body))
        try:
            msg = open_(body, Kind.KEYS, max_parts=len(UPLOAD_PARTS))
        except EnvelopeError as exc:
            raise ServeError(400, "bad_envelope", str(exc)) from exc
        if len(msg.parts) != len(UPLOAD_PARTS):
            raise ServeError(400, "bad_upload", f"a key upload has {len(UPLOAD_PARTS)} parts "
                             f"({', '.join(UPLOAD_PARTS)}), got {len(msg.parts)}")
        header_raw, ctx_raw, pk_raw, mult_raw, rot_raw = msg.parts
        header = _parse_header(header_raw)
        model = self._model_of(header)
        peer = _x25519_of(header)
        if not hmac.compare_digest(ctx_raw, model.context_bytes):
            raise ServeError(422, "context_mismatch", "the uploaded crypto context is not the "
                             f"one model {model.name!r} is compiled for")
        tag = _check_key_parts(model, pk_raw, mult_raw, rot_raw)
        try:
            public = backend.public_key_from_bytes(pk_raw)
        except (backend.SerializationError, RuntimeError, MemoryError) as exc:
            raise ServeError(400, "bad_public_key", f"public key part: {exc}") from exc
        if backend.key_tag_of(public) != tag:
            raise ServeError(400, "bad_public_key", "the public key's tag is not the one its "
                             "bytes carry")
        key_bytes = len(mult_raw) + len(rot_raw)
        zero = self._install(model, tag, public, mult_raw, rot_raw)
        try:
            return self._open(admission, model, tag, key_bytes, zero, peer,
                              {"public_key": pk_raw, "eval_mult_keys": mult_raw,
                               "rotation_keys": rot_raw})
        except BaseException:
            with self._fhe:
                self._keys.remove(tag)
            raise

    def _model_of(self, header: dict[str, Any]) -> Model:
        model = self.models.get(header["model"])
        if model is None:
            raise ServeError(404, "unknown_model", f"no model {header['model']!r}; this "
                             f"server offers {sorted(self.models)}")
        if header["digest"] != model.digest:
            raise ServeError(409, "model_mismatch", f"model {model.name!r} is now "
                             f"{model.digest[:12]}, the drone compiled {header['digest'][:12]}; "
                             "fetch the Program again")
        return model

    def _install(self, model: Model, tag: str, public: Any, mult_raw: memoryview | bytes,
                 rot_raw: memoryview | bytes) -> Any:
        """Load the session's evaluation keys; the exact zero under its public key."""
        with self._fhe:
            try:
                self._keys.install(model.context, tag, mult_raw, rot_raw, model.plan.rotations)
            except KeyUploadError as exc:
                status = 409 if isinstance(exc, KeyTagInUse) else 400
                raise ServeError(status, "bad_eval_keys", str(exc)) from exc
            try:
                return model.context.exact_zero(public, model.plan.input_level)
            except RuntimeError as exc:
                self._keys.remove(tag)
                raise ServeError(400, "bad_public_key", f"public key part: {exc}") from exc

    def _open(self, admission: Admission, model: Model, tag: str, key_bytes: int, zero: Any,
              peer: bytes, keys: dict[str, memoryview]) -> dict[str, Any]:
        """Agree the MAC key, sign the exchange, and enter the session in the table (`keys`:
        the checked key parts, for a store that keeps them)."""
        server_private, server_public = auth.keypair()
        try:
            shared = auth.shared_secret(server_private, peer)
        except ValueError as exc:
            raise ServeError(400, "bad_header", str(exc)) from exc
        sid, token = secrets.token_hex(16), auth.new_token()
        transcript = bytes.fromhex(admission.body_sha256)
        mac_key = auth.session_mac_key(shared, transcript, sid)
        session = Session(sid, admission.drone, model, auth.token_digest(token), mac_key, tag,
                          key_bytes, self.clock(), zero)
        self._enter(session, keys)
        confirm = auth.mac(mac_key, b"ciphernav/v2 session created",
                           transcript + sid.encode() + token.encode() + server_public)
        signature = identity.sign_session(self.server, identity.session_statement(
            transcript, sid, server_public, admission.drone, admission.nonce))
        return {"session_id": sid, "token": token, "server_x25519": server_public.hex(),
                "server_signature": signature.hex(), "drone": admission.drone,
                "model": model.name, "key_tag": tag, "key_bytes": key_bytes,
                "idle_timeout_seconds": self.config.session_idle_seconds,
                "confirm": confirm.hex()}

    def _enter(self, session: Session, keys: dict[str, memoryview]) -> None:
        """Enter a new session in the table, unless a cap was reached meanwhile (429)."""
        with self._table:
            live = list(self._sessions.values())
            full = (len(live) >= self.config.max_sessions
                    or sum(s.drone == session.drone for s in live)
                    >= self.config.max_sessions_per_drone)
            if not full:
                self._sessions[session.id] = session
        if full:
            raise ServeError(429, "too_many_sessions", "a session cap was reached while this "
                             "session was being set up; retry after one ends")

    # -- use ------------------------------------------------------------------------------
    def authorize(self, sid: str, token: str | None, drone: str) -> Session:
        """The live session `sid` if `token` is its bearer token and `drone` owns it (its idle
        clock is not reset here: only an authentic observation does that)."""
        self.reap()
        session = self._find(sid)
        if not token or not hmac.compare_digest(auth.token_digest(token),
                                                session.token_digest):
            raise ServeError(401, "bad_token", "missing or wrong bearer token for this session")
        if session.drone != drone:
            raise ServeError(403, "not_your_session", f"session {sid} belongs to another drone")
        return session

    def _find(self, sid: str) -> Session:
        """The live session `sid`; 410 if it expired, 404 if there is none."""
        with self._table:
            session = self._sessions.get(sid)
            why = self._gone.get(sid)
        if session is None:
            if why == "expired":
                raise ServeError(410, "session_expired", f"session {sid} expired after "
                                 f"{self.config.session_idle_seconds:.0f} s idle; open a new one")
            raise ServeError(404, "unknown_session", f"no live session {sid!r}")
        return session

    def act(self, session: Session, body: bytes | bytearray) -> bytes:
        """One encrypted decision: OBSERVATION envelope in, ACTION envelope out."""
        plan = session.model.plan
        n = plan.input_layout.num_cts
        try:
            msg = open_(body, Kind.OBSERVATION, key=session.mac_key, session_id=session.id)
        except EnvelopeError as exc:
            raise ServeError(400, "bad_envelope", str(exc)) from exc
        session.last_used = self.clock()  # authentic: the MAC verified
        if len(msg.parts) != n:
            raise ServeError(422, "wrong_ciphertext_count", f"model {session.model.name!r} "
                             f"takes {n} ciphertext(s), got {len(msg.parts)}")
        with self._fhe:
            self._advance(session, msg.seq)
            if not session.alive:
                raise ServeError(410, "session_expired", f"session {session.id} ended")
            try:
                for p in msg.parts:
                    session.model.shapes["ciphertext"].check(p, session.key_tag)
            except ForeignTag as exc:
                raise ServeError(422, "bad_ciphertext", f"a ciphertext encrypted under another "
                                 f"key than this session's: {exc}") from exc
            except ShapeError as exc:
                raise ServeError(400, "bad_ciphertext", str(exc)) from exc
            try:
                cts = [backend.ciphertext_from_bytes(p) for p in msg.parts]
            except (backend.SerializationError, RuntimeError, MemoryError) as exc:
                raise ServeError(400, "bad_ciphertext", str(exc)) from exc
            t0 = time.perf_counter()
            try:
                result = execute.run(session.model.context, plan, cts, key_tag=session.key_tag,
                                     zero=session.zero)
            except execute.ExecutionError as exc:
                raise ServeError(422, "bad_ciphertext", str(exc)) from exc
            except RuntimeError as exc:
                raise ServeError(422, "evaluation_failed", f"OpenFHE refused to evaluate "
                                 f"these ciphertexts: {exc}") from exc
            seconds = time.perf_counter() - t0
            out = [backend.ciphertext_to_bytes(c) for c in result.outputs]
        session.steps += 1
        session.last_used = self.clock()
        meta = json.dumps({"server_seconds": seconds, "step": session.steps}).encode()
        return seal(Kind.ACTION, [meta, *out], seq=msg.seq, key=session.mac_key,
                    session_id=session.id)

    def _advance(self, session: Session, seq: int) -> None:
        """Take `seq` as the session's last sequence number; 409 unless it is after the last
        one (a replayed or reordered observation). Called under the FHE lock."""
        if seq <= session.last_seq:
            raise ServeError(409, "replayed", f"sequence number {seq} is not after "
                             f"{session.last_seq} (replayed or reordered observation)")
        session.last_seq = seq

    def delete(self, session: Session) -> None:
        """End a session and drop its keys."""
        with self._table:
            if self._sessions.pop(session.id, None) is None:
                return
            session.alive = False
            self._bury(session.id, "deleted")
        with self._fhe:
            self._keys.remove(session.key_tag)

    def close(self) -> None:
        """Drop every session (server shutdown)."""
        with self._table:
            sessions = list(self._sessions.values())
        for s in sessions:
            self.delete(s)
