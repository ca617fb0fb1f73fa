"""Sessions kept in the fleet's key store (`serve.server.keystore`), held by any replica.

The single-process server's `SessionStore` with the store as the truth: a new session is
written to the store (fleet-wide caps checked there, under its lock) before its creation is
answered; a replica that is asked about a session it does not hold loads it from the store
(`ensure`, `load`) and notes the load, so that double loads (a session's keys in more than one
replica) are counted; every decision spends its sequence number in the store's ledger
(`KeyStore.advance`) before it is evaluated; deleting removes the session from the store,
and a replica still holding it finds that out at its next decision (410). Ending a replica
drops only what it holds: the sessions stay in the store for the others.

The caps on sessions and key bytes (in all and per drone) hold fleet-wide; a request body's
size caps hold in every replica alike; a signed head's nonce is noted in the store, so a head
one replica saw is refused by all; bytes in flight, upload slots and request rates are per
replica (`serve.server.gate`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from starlette.concurrency import run_in_threadpool

from ciphernav.config import ServerConfig
from ciphernav.fhe import backend
from ciphernav.serve.server.keystore import Entry, KeyStore
from ciphernav.serve.server.models import Model
from ciphernav.serve.server.sessions import Session, SessionStore
from ciphernav.serve.wire import identity
from ciphernav.serve.wire.errors import ServeError


def check_caps(cfg: ServerConfig, live: list[Entry], drone: str, more_bytes: int) -> None:
    """429 when one more session of `drone` holding `more_bytes` key bytes passes a cap."""
    mine = [e for e in live if e.drone == drone]
    if len(live) >= cfg.max_sessions:
        raise ServeError(429, "too_many_sessions", f"{len(live)} sessions are live in the "
                         "fleet, its cap; retry after one ends")
    if len(mine) >= cfg.max_sessions_per_drone:
        raise ServeError(429, "too_many_sessions", f"drone {drone!r} has {len(mine)} live "
                         f"sessions, its cap; delete one first")
    if sum(e.key_bytes for e in mine) + more_bytes > cfg.max_key_bytes_per_drone:
        raise ServeError(429, "key_memory_full", f"drone {drone!r} would hold more than its "
                         f"cap of {cfg.max_key_bytes_per_drone} key bytes")
    if sum(e.key_bytes for e in live) + more_bytes > cfg.max_total_key_bytes:
        raise ServeError(429, "key_memory_full", f"holding {more_bytes} more key bytes would "
                         f"exceed the fleet's cap of {cfg.max_total_key_bytes}")


class StoredSessions(SessionStore):
    """A replica's view of the fleet's sessions: the store is the truth, this process holds
    the keys of the sessions it has served."""

    def __init__(self, models: dict[str, Model], config: ServerConfig,
                 server: identity.ServerIdentity, keystore: KeyStore, replica: str,
                 **kw: Any) -> None:
        super().__init__(models, config, server, **kw)
        self.keystore = keystore
        self.replica = replica
        self.loaded_here = 0
        self._loading = threading.Lock()
        self._purged = self.clock()

    @classmethod
    def factory(cls, keystore: KeyStore, replica: str
                ) -> Callable[[dict[str, Model], ServerConfig, identity.ServerIdentity],
                              StoredSessions]:
        """A `create_app(sessions=...)` factory over `keystore`, naming this replica."""
        return lambda models, cfg, server: cls(models, cfg, server, keystore, replica)

    # -- bookkeeping ----------------------------------------------------------------------
    def live(self) -> int:
        """Live sessions in the whole fleet."""
        return len(self.keystore.census())

    def health(self) -> dict[str, Any]:
        loads = self.keystore.loads()
        with self._table:
            held = len(self._sessions)
        return {"fleet": {"replica": self.replica, "sessions_held": held,
                          "loaded_from_store": self.loaded_here,
                          "loads": sum(loads.values()),
                          "double_loads": sum(n - 1 for n in loads.values() if n > 1),
                          "loads_per_session": loads}}

    def nonce_claim(self) -> Callable[[str, str], None]:
        return self.keystore.claim_nonce

    def _evict(self, session: Session) -> None:
        """Drop a session's keys from this process only (the store keeps it)."""
        with self._table:
            session.alive = False
            if self._sessions.pop(session.id, None) is None:
                return
        with self._fhe:
            self._keys.remove(session.key_tag)

    def reap(self) -> list[str]:
        """Drop the keys of sessions this replica has not used for the idle time (the store
        expires sessions by their last use anywhere in the fleet); forget nonces older than
        twice the clock window (at most once per window)."""
        now = self.clock()
        window = self.config.clock_skew_seconds
        if now - self._purged > window:
            self._purged = now
            self.keystore.purge_nonces(2 * window)
        with self._table:
            old = [s for s in self._sessions.values()
                   if now - s.last_used > self.config.session_idle_seconds]
        for s in old:
            self._evict(s)
        return [s.id for s in old]

    # -- create ---------------------------------------------------------------------------
    def precheck(self, drone: str, length: int) -> None:
        self.reap()
        check_caps(self.config, self.keystore.census(), drone, length)

    def _enter(self, session: Session, keys: dict[str, Any]) -> None:
        def admit(live: list[Entry]) -> None:
            check_caps(self.config, live, session.drone, session.key_bytes)
            if any(e.key_tag == session.key_tag for e in live):
                raise ServeError(409, "bad_eval_keys", "these keys' tag already belongs to a "
                                 "live session; make a fresh key pair per session")

        meta = {"drone": session.drone, "model": session.model.name,
                "digest": session.model.digest, "key_tag": session.key_tag,
                "key_bytes": session.key_bytes}
        self.keystore.write(session.id, meta, session.mac_key, session.token_digest, keys,
                            admit)
        with self._table:
            self._sessions[session.id] = session
        self.keystore.mark_loaded(session.id, self.replica)

    # -- take up a stored session ---------------------------------------------------------
    async def ensure(self, sid: str) -> None:
        with self._table:
            if sid in self._sessions:
                return
        await run_in_threadpool(self.load, sid)

    def load(self, sid: str) -> None:
        """Take up session `sid` from the store (4xx when it is not there or lacks keys)."""
        with self._loading:
            with self._table:
                if sid in self._sessions:
                    return
            record = self.keystore.read(sid)
            model = self.models.get(record.model)
            if model is None or model.digest != record.digest:
                raise ServeError(409, "model_mismatch", f"session {sid} was opened for model "
                                 f"{record.model!r} {record.digest[:12]}, which this replica "
                                 "does not serve; open a new session")
            try:
                public = backend.public_key_from_bytes(record.keys["public_key"])
            except (backend.SerializationError, RuntimeError, MemoryError) as exc:
                raise ServeError(500, "key_store_unreadable", f"session {sid}'s public key "
                                 f"in the store cannot be read: {exc}") from exc
            zero = self._install(model, record.key_tag, public, record.keys["eval_mult_keys"],
                                 record.keys["rotation_keys"])
            session = Session(sid, record.drone, model, record.token_digest, record.mac_key,
                              record.key_tag, record.key_bytes, self.clock(), zero,
                              last_seq=record.last_seq)
            with self._table:
                self._sessions[sid] = session
            self.loaded_here += 1
        self.keystore.mark_loaded(sid, self.replica)

    def _find(self, sid: str) -> Session:
        with self._table:
            session = self._sessions.get(sid)
        if session is None:
            raise ServeError(404, "unknown_session", f"no live session {sid!r}")
        return session

    # -- use and end ----------------------------------------------------------------------
    def _advance(self, session: Session, seq: int) -> None:
        try:
            self.keystore.advance(session.id, seq)
        except ServeError as exc:
            if exc.status == 410 or exc.code == "unknown_session":
                session.alive = False
            raise
        session.last_seq = seq

    def act(self, session: Session, body: bytes | bytearray) -> bytes:
        """One decision (the base's); a session the store says has ended leaves this
        replica."""
        try:
            return super().act(session, body)
        finally:
            if not session.alive:
                self._evict(session)

    def delete(self, session: Session) -> None:
        """End a session fleet-wide: out of the store, and its keys out of this replica."""
        self.keystore.remove(session.id, "deleted")
        self._evict(session)

    def close(self) -> None:
        """Drop what this replica holds (replica shutdown); the store keeps the sessions."""
        with self._table:
            sessions = list(self._sessions.values())
        for s in sessions:
            self._evict(s)
