"""The fleet's key store: every session written once to a directory all replicas can read.

A fleet (`serve.fleet`) runs several server processes; any of them must be able to take up any
session, so a session's evaluation keys and state live here, not in one process. The store is
a directory (on a shared filesystem across machines):

    ROOT/.lock                    held (flock) while sessions are counted and one is admitted
    ROOT/sessions/SID/meta.json   drone, model, digest, key tag, key bytes, the SHA-256 of each
                                  key part, creation time: not secret, in the clear
    ROOT/sessions/SID/secrets.bin MAC key and bearer-token digest, sealed (AES-256-GCM) under
                                  the server's store key, bound to SID and to meta.json's bytes
    ROOT/sessions/SID/ledger.bin  last sequence number and last use (wall clock), sealed,
                                  bound to SID; rewritten under ledger.lock by every decision
    ROOT/sessions/SID/*.key       the public key, relinearisation and rotation keys, as the
                                  drone uploaded them (public material; their hashes are in
                                  meta.json, so a changed byte is refused at load)
    ROOT/sessions/SID/loaded/R    one empty file per replica R that loaded the session
    ROOT/gone/SID                 "deleted" or "expired": why a session is no longer here
    ROOT/nonces/H                 one empty file per signed request head seen by any replica
                                  (H: hash of drone and nonce), kept for twice the clock window
    ROOT/tmp/                     sessions being written; never counted, removed on failure

A session is written whole into `tmp/` and renamed into `sessions/` under the store lock,
after the fleet-wide caps (sessions, key bytes, in all and per drone) and the key-tag rule
(one live session per key tag) were checked against what is there; so there is never a
half-written session, and the caps hold across replicas. A write that fails names its cause:
507 when the disk is full, 503 when the store cannot be written.

Sequence numbers: `advance` reads the ledger, refuses a number that is not after the last one
(409) and writes the new one (fsync) before the decision is evaluated, all under the session's
ledger lock. So a number is spent fleet-wide before its answer exists; a replica that dies
mid-decision leaves it spent, the drone's retry seals the same observation under the next
number, and no replica accepts an old number again: there is no replay window across a move.

The store key is 32 random bytes in a 0600 file (`StoreKey.load_or_create`), given to every
replica at start-up (by path: it never travels through Ray); without it the secrets are
unreadable. Sessions idle for longer than the idle time (by the ledger's wall clock) expire
when the store is next counted.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
import secrets
import shutil
import stat
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidTag
from cryptography.hazmat.primitives.ciphers.aead import AESGCM

from ciphernav.serve.wire.errors import ServeError

KEY_PARTS = ("public_key", "eval_mult_keys", "rotation_keys")
FORMAT = 1
_SID = re.compile(r"[0-9a-f]{32}")
_AD = b"ciphernav/keystore/v1 "
_NONCE = 12


class StoreKeyError(ValueError):
    """A store key file that cannot be used as it is."""


class StoreKey:
    """The server's store key: seals the secrets and ledgers of the key store."""

    def __init__(self, key: bytes) -> None:
        if len(key) != 32:
            raise StoreKeyError("a store key is 32 bytes")
        self._aead = AESGCM(key)

    @classmethod
    def load_or_create(cls, path: Path) -> StoreKey:
        """The key in `path` (64 hex digits, mode 0600), made there if the file is absent."""
        path = Path(path)
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_hex(32) + "\n")
        try:
            mode = path.stat().st_mode
            text = path.read_text().strip()
        except OSError as exc:
            raise StoreKeyError(f"cannot read the store key {path}: {exc}") from exc
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise StoreKeyError(f"the store key {path} is readable by others (mode "
                                f"{stat.S_IMODE(mode):o}); run `chmod 600 {path}`")
        if not re.fullmatch(r"[0-9a-f]{64}", text):
            raise StoreKeyError(f"the store key {path} must hold 64 lower-case hex digits")
        return cls(bytes.fromhex(text))

    def seal(self, data: bytes, bound: bytes) -> bytes:
        """`data` encrypted and authenticated, bound to `bound` (associated data)."""
        nonce = os.urandom(_NONCE)
        return nonce + self._aead.encrypt(nonce, data, _AD + bound)

    def open(self, sealed: bytes, bound: bytes) -> bytes:
        """The data `seal` sealed with the same `bound`; InvalidTag otherwise."""
        return self._aead.decrypt(sealed[:_NONCE], sealed[_NONCE:], _AD + bound)


@dataclass(frozen=True)
class Entry:
    """A live stored session as the caps see it."""

    id: str
    drone: str
    key_tag: str
    key_bytes: int


@dataclass(frozen=True)
class Record:
    """Everything a replica needs to take up a stored session."""

    id: str
    drone: str
    model: str
    digest: str
    key_tag: str
    key_bytes: int
    mac_key: bytes
    token_digest: bytes
    last_seq: int
    keys: dict[str, bytes]


def _write_error(exc: OSError, where: Path) -> ServeError:
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return ServeError(507, "key_store_full", f"the key store is full ({exc.strerror} "
                          f"writing {where}); free space there or point --key-store elsewhere; "
                          "nothing of this session was kept")
    return ServeError(503, "key_store_unwritable", f"the key store cannot be written "
                      f"({exc.strerror or exc} at {where}); check its path and permissions; "
                      "nothing of this session was kept")


def _write(path: Path, data: bytes | memoryview) -> None:
    with open(path, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())


@contextlib.contextmanager
def _locked(path: Path) -> Iterator[None]:
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


class KeyStore:
    """A directory of sessions shared by the fleet's replicas (layout in the module doc)."""

    def __init__(self, root: Path, key: StoreKey, idle_seconds: float,
                 wall: Callable[[], float] = time.time) -> None:
        self.root = Path(root)
        self.key = key
        self.idle_seconds = idle_seconds
        self.wall = wall
        self.sessions = self.root / "sessions"
        self.tombs = self.root / "gone"
        self.tmp = self.root / "tmp"
        self.nonces = self.root / "nonces"

    def prepare(self) -> KeyStore:
        """Make the store's folders (a clear error when the root cannot hold them)."""
        try:
            for d in (self.sessions, self.tombs, self.tmp, self.nonces):
                d.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise _write_error(exc, self.root) from exc
        return self

    def _dir(self, sid: str) -> Path:
        if not _SID.fullmatch(sid):
            raise ServeError(404, "unknown_session", f"no live session {sid[:64]!r}")
        return self.sessions / sid

    # -- sealed files ---------------------------------------------------------------------
    def _ledger(self, sid: str, d: Path) -> dict:
        try:
            return json.loads(self.key.open((d / "ledger.bin").read_bytes(),
                                            b"ledger " + sid.encode()))
        except FileNotFoundError:
            raise
        except (InvalidTag, ValueError) as exc:
            raise ServeError(500, "key_store_unreadable", f"session {sid}'s ledger does not "
                             "open under this server's store key (another --store-key, or "
                             "the file was altered)") from exc

    def _put_ledger(self, sid: str, d: Path, last_seq: int, last_used: float) -> None:
        tmp = d / "ledger.bin.new"
        _write(tmp, self.key.seal(json.dumps({"last_seq": last_seq, "last_used": last_used})
                                  .encode(), b"ledger " + sid.encode()))
        os.replace(tmp, d / "ledger.bin")

    # -- counting and expiry --------------------------------------------------------------
    def census(self) -> list[Entry]:
        """The live sessions; those idle past the idle time expire on the way."""
        out = []
        now = self.wall()
        for d in sorted(self.sessions.iterdir()) if self.sessions.is_dir() else []:
            try:
                meta = json.loads((d / "meta.json").read_text())
                used = float(self._ledger(d.name, d)["last_used"])
            except (OSError, ValueError):
                continue  # removed meanwhile
            if now - used > self.idle_seconds:
                self.remove(d.name, "expired", only_if_idle=True)
                continue
            out.append(Entry(d.name, meta["drone"], meta["key_tag"], int(meta["key_bytes"])))
        return out

    # -- writing a session once -----------------------------------------------------------
    def write(self, sid: str, meta: dict, mac_key: bytes, token_digest: bytes,
              keys: dict[str, memoryview], admit: Callable[[list[Entry]], None]) -> None:
        """Write a new session whole, then let `admit` (the caps, raising ServeError) see
        the live sessions and enter it under the store lock; nothing stays on failure."""
        d = self._dir(sid)
        tmp = self.tmp / f"{sid}.{secrets.token_hex(4)}"
        try:
            try:
                tmp.mkdir(parents=True)
                (tmp / "loaded").mkdir()
                hashes = {}
                for part in KEY_PARTS:
                    _write(tmp / f"{part}.key", keys[part])
                    hashes[part] = hashlib.sha256(keys[part]).hexdigest()
                meta_bytes = json.dumps({**meta, "format": FORMAT, "sha256": hashes,
                                         "created": self.wall()}, sort_keys=True).encode()
                _write(tmp / "meta.json", meta_bytes)
                _write(tmp / "secrets.bin", self.key.seal(json.dumps(
                    {"mac_key": mac_key.hex(), "token_digest": token_digest.hex()}).encode(),
                    self._secrets_bound(sid, meta_bytes)))
                self._put_ledger(sid, tmp, 0, self.wall())
            except OSError as exc:
                raise _write_error(exc, tmp) from exc
            with _locked(self.root / ".lock"):
                entries = self.census()
                admit(entries)
                try:
                    os.rename(tmp, d)
                except OSError as exc:
                    raise _write_error(exc, d) from exc
        finally:
            shutil.rmtree(tmp, ignore_errors=True)

    @staticmethod
    def _secrets_bound(sid: str, meta_bytes: bytes) -> bytes:
        return b"secrets " + sid.encode() + hashlib.sha256(meta_bytes).digest()

    # -- reading a session ----------------------------------------------------------------
    def gone(self, sid: str) -> str | None:
        """Why `sid` is no longer in the store ("deleted", "expired"), or None."""
        try:
            return (self.tombs / self._dir(sid).name).read_text().strip() or None
        except OSError:
            return None

    def _missing(self, sid: str) -> ServeError:
        why = self.gone(sid)
        if why == "expired":
            return ServeError(410, "session_expired", f"session {sid} expired after "
                              f"{self.idle_seconds:.0f} s idle; open a new one")
        if why == "deleted":
            return ServeError(410, "session_deleted", f"session {sid} was deleted; open a "
                              "new one")
        return ServeError(404, "unknown_session", f"no live session {sid!r}")

    def read(self, sid: str) -> Record:
        """A stored session, checked: 404/410 when it is not there, 404 when its keys are
        missing, 500 when its secrets do not open under this store key."""
        d = self._dir(sid)
        try:
            meta_bytes = (d / "meta.json").read_bytes()
        except OSError:
            raise self._missing(sid) from None
        meta = json.loads(meta_bytes)
        try:
            sealed = (d / "secrets.bin").read_bytes()
            keys = {p: (d / f"{p}.key").read_bytes() for p in KEY_PARTS}
            ledger = self._ledger(sid, d)
        except FileNotFoundError as exc:
            raise ServeError(404, "session_keys_missing", f"session {sid} is in the key store "
                             f"but {Path(exc.filename).name} is missing there; open a new "
                             "session") from exc
        for part, data in keys.items():
            if hashlib.sha256(data).hexdigest() != meta["sha256"][part]:
                raise ServeError(500, "key_store_unreadable", f"session {sid}'s {part} in "
                                 "the key store is not what was uploaded (altered on disk)")
        try:
            secret = json.loads(self.key.open(sealed, self._secrets_bound(sid, meta_bytes)))
        except InvalidTag as exc:
            raise ServeError(500, "key_store_unreadable", f"session {sid}'s secrets do not "
                             "open under this server's store key (another --store-key, or "
                             "altered on disk)") from exc
        return Record(sid, meta["drone"], meta["model"], meta["digest"], meta["key_tag"],
                      int(meta["key_bytes"]), bytes.fromhex(secret["mac_key"]),
                      bytes.fromhex(secret["token_digest"]), int(ledger["last_seq"]), keys)

    def mark_loaded(self, sid: str, replica: str) -> None:
        """Note that `replica` holds `sid`'s keys (counted by `loads`)."""
        with contextlib.suppress(OSError):
            (self._dir(sid) / "loaded" / replica).touch()

    def loads(self) -> dict[str, int]:
        """Per live session, how many replicas have loaded its keys."""
        out = {}
        for d in self.sessions.iterdir() if self.sessions.is_dir() else []:
            with contextlib.suppress(OSError):
                out[d.name] = sum(1 for _ in (d / "loaded").iterdir())
        return out

    # -- signed heads seen anywhere in the fleet -------------------------------------------
    def claim_nonce(self, drone: str, nonce: str) -> None:
        """Note a signed head's nonce fleet-wide; 401 if any replica saw it already."""
        name = hashlib.sha256(f"{drone}\0{nonce}".encode()).hexdigest()[:40]
        try:
            os.close(os.open(self.nonces / name, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except FileExistsError:
            raise ServeError(401, "replayed_request", "this request head was seen before "
                             "(replayed); sign every request afresh") from None
        except OSError as exc:
            raise _write_error(exc, self.nonces) from exc

    def purge_nonces(self, older_than: float) -> None:
        """Forget nonces noted more than `older_than` seconds ago (outside the clock window,
        their heads are refused as stale anyway)."""
        horizon = self.wall() - older_than
        for p in self.nonces.iterdir() if self.nonces.is_dir() else []:
            with contextlib.suppress(OSError):
                if p.stat().st_mtime < horizon:
                    p.unlink()

    # -- decisions and endings ------------------------------------------------------------
    def advance(self, sid: str, seq: int) -> None:
        """Spend sequence number `seq` of `sid` fleet-wide (409 unless after the last)."""
        d = self._dir(sid)
        try:
            with _locked(d / "ledger.lock"):
                ledger = self._ledger(sid, d)
                last = int(ledger["last_seq"])
                if seq <= last:
                    raise ServeError(409, "replayed", f"sequence number {seq} is not after "
                                     f"{last} (replayed or reordered observation)")
                self._put_ledger(sid, d, seq, self.wall())
        except FileNotFoundError:
            raise self._missing(sid) from None

    def remove(self, sid: str, why: str, only_if_idle: bool = False) -> None:
        """End a stored session: a tombstone saying `why`, then its folder goes."""
        d = self._dir(sid)
        with contextlib.suppress(FileNotFoundError):
            with _locked(d / "ledger.lock"):
                if only_if_idle and self.wall() - float(
                        self._ledger(sid, d)["last_used"]) <= self.idle_seconds:
                    return
                (self.tombs / sid).write_text(why)
                shutil.rmtree(d, ignore_errors=True)
