"""Enrolment and signed request heads: who a drone is, and which server it talks to.

An operator enrols each drone once (`ciphernav enroll --name D1 --drones FILE --out DIR`):

- the drone gets a long-term Ed25519 identity, written with the server's public identity key
  (which the drone pins) into `DIR/D1.drone.json`, mode 0600 (`DroneCredentials`);
- its public key is added to the server's allow-list `FILE` (`AllowList`, JSON
  ``{"version": 1, "drones": {"D1": "<hex>"}}``);
- the server's own identity (`ServerIdentity`, a 0600 file beside the allow-list unless named)
  is made on first use, by `enroll` or by `ciphernav serve`.

Every POST and DELETE carries a signed head (`sign_request`), checked by the server before
it reads a byte of the body:

    X-Ciphernav-Wire: 2
    X-Ciphernav-Drone: D1
    X-Ciphernav-Time: unix seconds (within the server's clock window)
    X-Ciphernav-Nonce: 32 hex digits, never reused within the window
    X-Ciphernav-Body-Sha256: SHA-256 of the body the request will carry
    X-Ciphernav-Signature: Ed25519 over "ciphernav/v2 request", method, path, body length,
                           time, nonce and body hash (`request_statement`)

The body hash makes the head's signature cover the whole upload transcript: the server
refuses a body whose hash differs. The server answers a session creation with its signature
over `session_statement` (upload hash, session id, its X25519 value, drone name, nonce),
which the drone verifies against the pinned key. Ed25519 is RFC 8032 (`serve.wire.auth`).
"""

from __future__ import annotations

import json
import os
import re
import secrets
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path

from ciphernav.serve.wire import auth
from ciphernav.serve.wire.envelope import VERSION

WIRE_HEADER = "x-ciphernav-wire"
DRONE_HEADER = "x-ciphernav-drone"
TIME_HEADER = "x-ciphernav-time"
NONCE_HEADER = "x-ciphernav-nonce"
BODY_HEADER = "x-ciphernav-body-sha256"
SIGNATURE_HEADER = "x-ciphernav-signature"
SIGNED_HEADERS = (WIRE_HEADER, DRONE_HEADER, TIME_HEADER, NONCE_HEADER, BODY_HEADER,
                  SIGNATURE_HEADER)
NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
NONCE = re.compile(r"[0-9a-f]{32}")
HEX64 = re.compile(r"[0-9a-f]{64}")
_REQUEST = b"ciphernav/v2 request"
_SESSION = b"ciphernav/v2 session"
ALLOW_LIST_VERSION = 1


class IdentityError(ValueError):
    """An identity, credentials or allow-list file that cannot be used as it is."""


def check_name(name: str) -> str:
    """A drone name: 1-64 letters, digits, '_', '.', '-', starting with a letter or digit."""
    if not isinstance(name, str) or not NAME.fullmatch(name):
        raise IdentityError(f"drone name {name!r} is not 1-64 letters, digits, '_', '.' or '-' "
                            "starting with a letter or digit")
    return name


def _write_private(path: Path, text: str) -> Path:
    """Write `text` to `path` atomically with mode 0600 (never readable by others)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        os.fchmod(fd, 0o600)
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _read_private(path: Path, what: str) -> dict:
    try:
        mode = path.stat().st_mode
        text = path.read_text()
    except OSError as exc:
        raise IdentityError(f"cannot read the {what} {path}: {exc}") from exc
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise IdentityError(f"the {what} {path} is readable by others (mode "
                            f"{stat.S_IMODE(mode):o}); run `chmod 600 {path}`")
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise IdentityError(f"the {what} {path} is not JSON: {exc}") from exc
    if not isinstance(data, dict):
        raise IdentityError(f"the {what} {path} must hold a JSON object")
    return data


def _key(data: dict, field: str, path: Path) -> bytes:
    value = data.get(field)
    if not isinstance(value, str) or not HEX64.fullmatch(value):
        raise IdentityError(f"{path}: {field!r} must be 32 bytes in lower-case hex")
    return bytes.fromhex(value)


@dataclass(frozen=True)
class ServerIdentity:
    """The server's long-term Ed25519 key; drones pin `public_key`."""

    private_key: bytes
    public_key: bytes

    @classmethod
    def load_or_create(cls, path: Path) -> ServerIdentity:
        """The identity in `path`, made (mode 0600) if the file does not exist yet."""
        path = Path(path)
        if not path.exists():
            private, public = auth.identity_keypair()
            _write_private(path, json.dumps({"private_key": private.hex(),
                                             "public_key": public.hex()}, indent=1))
        data = _read_private(path, "server identity")
        private = _key(data, "private_key", path)
        if auth.identity_public(private) != _key(data, "public_key", path):
            raise IdentityError(f"{path}: the public key does not belong to the private key")
        return cls(private, auth.identity_public(private))


@dataclass(frozen=True)
class DroneCredentials:
    """What a drone holds: its name, its private identity key, the server key it pins."""

    name: str
    private_key: bytes
    server_public_key: bytes

    @property
    def public_key(self) -> bytes:
        """The drone's public identity key (the allow-list's entry)."""
        return auth.identity_public(self.private_key)

    def save(self, path: Path) -> Path:
        """Write the credentials to `path`, mode 0600."""
        return _write_private(Path(path), json.dumps({
            "name": self.name, "private_key": self.private_key.hex(),
            "public_key": self.public_key.hex(),
            "server_public_key": self.server_public_key.hex()}, indent=1))

    @classmethod
    def load(cls, path: Path) -> DroneCredentials:
        """Credentials written by `save`; refused if others may read the file."""
        path = Path(path)
        data = _read_private(path, "drone credentials")
        name = check_name(data.get("name", ""))
        return cls(name, _key(data, "private_key", path), _key(data, "server_public_key", path))


@dataclass(frozen=True)
class AllowList:
    """The drones a server serves: name -> public identity key."""

    drones: dict[str, bytes]

    @classmethod
    def load(cls, path: Path) -> AllowList:
        """Read the allow-list; an absent or malformed file is an IdentityError."""
        path = Path(path)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise IdentityError(f"cannot read the drone allow-list {path}: {exc}; enrol a "
                                "drone with `ciphernav enroll --name NAME --drones "
                                f"{path} --out DIR`") from exc
        if not isinstance(data, dict) or data.get("version") != ALLOW_LIST_VERSION \
                or not isinstance(data.get("drones"), dict):
            raise IdentityError(f"{path} is not a version-{ALLOW_LIST_VERSION} drone allow-list "
                                '({"version": 1, "drones": {name: public key hex}})')
        drones = {}
        for name, key in data["drones"].items():
            check_name(name)
            if not isinstance(key, str) or not HEX64.fullmatch(key):
                raise IdentityError(f"{path}: drone {name!r} needs a 32-byte hex public key")
            drones[name] = bytes.fromhex(key)
        return cls(drones)

    def with_drone(self, name: str, public_key: bytes) -> AllowList:
        """This list plus (or with a new key for) drone `name`."""
        return AllowList({**self.drones, check_name(name): public_key})

    def save(self, path: Path) -> Path:
        """Write the list (atomically; public keys only, so mode 0600 is a precaution)."""
        return _write_private(Path(path), json.dumps(
            {"version": ALLOW_LIST_VERSION,
             "drones": {n: k.hex() for n, k in sorted(self.drones.items())}}, indent=1))


@dataclass(frozen=True)
class Enrolment:
    """What `enrol` made: the drone's credentials file and the server key it pins."""

    credentials_path: Path
    drone_public_key: bytes
    server_public_key: bytes


def default_server_identity(drones_file: Path) -> Path:
    """Where the server's identity lives unless named: beside the allow-list."""
    return Path(drones_file).with_name("server_identity.json")


def enrol(name: str, drones_file: Path, out_dir: Path,
          server_identity: Path | None = None) -> Enrolment:
    """Make drone `name`'s identity in `out_dir`, add it to `drones_file` (created if absent),
    and pin the server's identity (made if absent) in the drone's credentials."""
    check_name(name)
    drones_file = Path(drones_file)
    server = ServerIdentity.load_or_create(server_identity or
                                           default_server_identity(drones_file))
    allow = AllowList.load(drones_file) if drones_file.exists() else AllowList({})
    private, public = auth.identity_keypair()
    creds = DroneCredentials(name, private, server.public_key)
    path = creds.save(Path(out_dir) / f"{name}.drone.json")
    allow.with_drone(name, public).save(drones_file)
    return Enrolment(path, public, server.public_key)


# -- signed request heads ---------------------------------------------------------------------
def request_statement(method: str, path: str, length: int, time: str, nonce: str,
                      body_sha256: str) -> bytes:
    """The bytes a request head's signature covers."""
    return "\n".join((method.upper(), path, str(length), time, nonce, body_sha256)).encode()


def sign_request(creds: DroneCredentials, method: str, path: str, body_sha256: str,
                 length: int, now: float) -> dict[str, str]:
    """The signed head of a request carrying `length` body bytes hashing to `body_sha256`."""
    time, nonce = f"{now:.3f}", secrets.token_hex(16)
    statement = request_statement(method, path, length, time, nonce, body_sha256)
    return {WIRE_HEADER: str(VERSION), DRONE_HEADER: creds.name, TIME_HEADER: time,
            NONCE_HEADER: nonce, BODY_HEADER: body_sha256,
            SIGNATURE_HEADER: auth.sign(creds.private_key, _REQUEST, statement).hex()}


def verify_request(public_key: bytes, method: str, path: str, length: int,
                   headers: dict[str, str]) -> bool:
    """Whether the signed head in `headers` is the drone's, for this method, path, length."""
    try:
        signature = bytes.fromhex(headers[SIGNATURE_HEADER])
    except ValueError:
        return False
    statement = request_statement(method, path, length, headers[TIME_HEADER],
                                  headers[NONCE_HEADER], headers[BODY_HEADER])
    return auth.verify_signature(public_key, _REQUEST, statement, signature)


def session_statement(transcript: bytes, session_id: str, server_x25519: bytes, drone: str,
                      nonce: str) -> bytes:
    """What the server signs when it opens a session: the upload's hash, the session id, its
    X25519 value, the drone's name and the upload request's nonce."""
    return b"\n".join((transcript.hex().encode(), session_id.encode(), server_x25519.hex()
                       .encode(), drone.encode(), nonce.encode()))


def sign_session(server: ServerIdentity, statement: bytes) -> bytes:
    """The server's signature over a `session_statement`."""
    return auth.sign(server.private_key, _SESSION, statement)


def verify_session(server_public_key: bytes, statement: bytes, signature: bytes) -> bool:
    """The drone's check of `sign_session` against the server key it pinned."""
    return auth.verify_signature(server_public_key, _SESSION, statement, signature)
