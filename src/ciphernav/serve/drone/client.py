"""The drone's side: keys, encryption, upload, authenticated requests, decryption.

The secret key is made here and stays here (in this process, or in a 0600 file the user names);
only the context, the public key and evaluation keys are uploaded. The drone is enrolled
(`serve.wire.identity`): it signs the head of every POST and DELETE with its Ed25519 key, the
head of the key upload naming the SHA-256 of the whole upload, and it verifies the server's
signature over the session's key exchange against the server key it pinned at enrolment, so
neither side can be handed substituted keys or X25519 values. The drone fetches the Program from
the server, checks it against the advertised digest, and compiles it itself (the compile is
deterministic), so it knows the input layout, the rotations to make keys for, and how to decode
the output.

Faults the flight loop must survive are raised as distinct exceptions: `ServerUnavailable`
(connection refused, reset, timed out: the server is gone), `IntegrityError` (a response that
fails its MAC: tampered on the way), `ServeError` (the server refused the request).

A decision whose request fails in transport or with a 500/502/503/504 (a fleet replica that
died mid-decision, `serve.fleet`) is retried a bounded number of times (`DroneSession.retries`,
waits doubling from `retry_wait`): only that decision is re-sent, its observation sealed afresh
under the next sequence number, so sequence numbers stay strictly increasing. Every request
of a session names it in the `serve_multiplexed_model_id` header, the fleet's routing hint
for session affinity (unsigned, ignored by a single server).
"""

from __future__ import annotations

import hashlib
import json
import ssl
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from ciphernav.config import CKKSConfig
from ciphernav.fhe import backend, execute
from ciphernav.fhe.compile import Plan, compile
from ciphernav.fhe.program import Program
from ciphernav.serve.wire import auth, identity
from ciphernav.serve.wire.bundle import program_from_bundle
from ciphernav.serve.wire.envelope import EnvelopeError, Kind, open_, seal, seal_stream
from ciphernav.serve.wire.errors import ServeError

#: OpenFHE writes new evaluation keys into process-global maps and serialises them from
#: there; drones sharing one process make and serialise their keys one at a time.
_KEYGEN_LOCK = threading.Lock()
UPLOAD_CHUNK = 1 << 20
#: the header Ray Serve's proxy routes multiplexed requests by (serve.fleet: the session id)
ROUTE_HEADER = "serve_multiplexed_model_id"
#: statuses after which a decision is re-sent (a replica or its proxy failing mid-request)
RETRY_STATUSES = (500, 502, 503, 504)

Progress = Callable[[int, int], None]


class ServerUnavailable(ConnectionError):
    """The server cannot be reached (refused, reset, timed out)."""


class IntegrityError(ValueError):
    """A server response that fails authentication or does not answer our request."""


@dataclass
class StepResult:
    """One encrypted decision and what it cost."""

    action: np.ndarray
    encrypt_seconds: float
    network_seconds: float
    server_seconds: float
    decrypt_seconds: float
    bytes_up: int
    bytes_down: int
    retries: int = 0

    @property
    def step_seconds(self) -> float:
        """Wall time of the whole decision, observation to action."""
        return (self.encrypt_seconds + self.network_seconds + self.server_seconds
                + self.decrypt_seconds)


class NavClient:
    """HTTP(S) access to a navigation server (any httpx.Client, or FastAPI's TestClient).

    `credentials` (the drone's enrolment) sign every POST and DELETE; without them only the
    GET endpoints work. `ca_cert` trusts a server certificate (e.g. self-signed) for
    `https://` URLs.
    """

    def __init__(self, base_url: str | None = None, *, http: httpx.Client | None = None,
                 credentials: identity.DroneCredentials | None = None,
                 timeout: float = 300.0, ca_cert: Path | None = None,
                 wall: Callable[[], float] = time.time) -> None:
        self.credentials = credentials
        self.wall = wall
        if http is None:
            if base_url is None:
                raise ValueError("give the server's base URL or an httpx client")
            verify: ssl.SSLContext | bool = True
            if ca_cert is not None:
                verify = ssl.create_default_context(cafile=str(ca_cert))
            http = httpx.Client(base_url=base_url, timeout=timeout, verify=verify)
        self.http = http

    def request(self, method: str, path: str, **kwargs: Any) -> httpx.Response:
        """One request; transport failures -> ServerUnavailable, JSON errors -> ServeError."""
        try:
            resp = self.http.request(method, path, **kwargs)
        except httpx.TransportError as exc:
            raise ServerUnavailable(f"server unreachable ({type(exc).__name__}: {exc})") from exc
        if resp.status_code >= 400:
            try:
                err = resp.json()["error"]
                raise ServeError(resp.status_code, err["code"], err["message"])
            except (ValueError, KeyError, TypeError):
                raise ServeError(resp.status_code, "http_error", resp.text[:200]) from None
        return resp

    def signed(self, method: str, path: str, body: bytes = b"", *,
               stream: tuple[int, str, Iterator[bytes]] | None = None,
               headers: dict[str, str] | None = None) -> httpx.Response:
        """A POST or DELETE under this drone's signed head: `body`, or `stream` = (length,
        SHA-256 hex, chunks) for an upload too large to hold twice."""
        if self.credentials is None:
            raise ValueError("this request must be signed: give the NavClient the drone's "
                             "credentials (`ciphernav enroll` writes them)")
        length, digest, content = stream or (len(body), hashlib.sha256(body).hexdigest(), body)
        head = identity.sign_request(self.credentials, method, path, digest, length,
                                     self.wall())
        return self.request(method, path, content=content,
                            headers={**(headers or {}), **head,
                                     "Content-Length": str(length),
                                     "Content-Type": "application/octet-stream"})

    def health(self) -> dict[str, Any]:
        """GET /healthz."""
        return self.request("GET", "/healthz").json()

    def models(self) -> list[dict[str, Any]]:
        """GET /v1/models."""
        return self.request("GET", "/v1/models").json()["models"]

    def describe(self, name: str | None) -> dict[str, Any]:
        """One model's description (the only one when `name` is None and there is one)."""
        models = self.models()
        if name is None:
            if len(models) != 1:
                raise ServeError(400, "choose_model", "the server offers "
                                 f"{[m['name'] for m in models]}; name one with --model")
            return models[0]
        for m in models:
            if m["name"] == name:
                return m
        raise ServeError(404, "unknown_model", f"no model {name!r}; the server offers "
                         f"{[m['name'] for m in models]}")

    def program(self, description: dict[str, Any]) -> Program:
        """Download a model's Program and check it is the advertised one."""
        bundle = self.request("GET", f"/v1/models/{description['name']}/program").content
        if hashlib.sha256(bundle).hexdigest() != description["digest"]:
            raise IntegrityError(f"Program of {description['name']!r} does not match its "
                                 "advertised digest")
        return program_from_bundle(bundle)

    def close(self) -> None:
        """Close the connection pool."""
        self.http.close()


def encode_observation(obs: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """A stacked uint8 frame as the floats in [0, 1] the model takes."""
    obs = np.asarray(obs)
    if obs.shape != tuple(shape):
        raise ValueError(f"observation has shape {obs.shape}, the model takes {tuple(shape)}")
    return obs.astype(np.float64) / 255.0


@dataclass
class KeyUpload:
    """What opening a session cost: key generation, bytes and time to upload them."""

    keygen_seconds: float
    upload_bytes: int
    upload_seconds: float
    parts: dict[str, int] = field(default_factory=dict)


def transcript_digest(pieces: Iterator[bytes]) -> bytes:
    """SHA-256 of an envelope's pieces (the upload transcript), without joining them."""
    h = hashlib.sha256()
    for piece in pieces:
        h.update(piece)
    return h.digest()


def _chunks(pieces: Iterator[bytes], total: int, progress: Progress | None) -> Iterator[bytes]:
    """The envelope's pieces in upload-sized chunks."""
    sent = 0
    for piece in pieces:
        view = memoryview(piece)
        for start in range(0, len(view), UPLOAD_CHUNK):
            chunk = bytes(view[start:start + UPLOAD_CHUNK])
            yield chunk
            sent += len(chunk)
            if progress is not None:
                progress(sent, total)


class DroneSession:
    """A live encrypted session: the drone's keys, the session secrets and its sequence."""

    def __init__(self, client: NavClient, description: dict[str, Any], program: Program,
                 plan: Plan, ctx: backend.Context, keys: backend.Keys, session_id: str,
                 token: str, mac_key: bytes, upload: KeyUpload) -> None:
        self.client = client
        self.description = description
        self.program = program
        self.plan = plan
        self.ctx = ctx
        self.keys = keys
        self.session_id = session_id
        self.token = token
        self.mac_key = mac_key
        self.upload = upload
        self.seq = 0
        self.retries = 2
        self.retry_wait = 0.5

    @classmethod
    def open(cls, client: NavClient, model: str | None = None, *,
             ckks: CKKSConfig | None = None, secret_key_path: Path | None = None,
             progress: Progress | None = None,
             log: Callable[[str], None] | None = None) -> DroneSession:
        """Fetch and compile the model, make keys, upload the public ones, agree a MAC key."""
        say = log or (lambda _: None)
        creds = client.credentials
        if creds is None:
            raise ValueError("opening a session needs the drone's enrolment credentials "
                             "(`ciphernav enroll` writes them; NavClient(credentials=...))")
        description = client.describe(model)
        program = client.program(description)
        plan = compile(program, ckks)
        if (plan.params.to_dict() != description["ckks"]
                or [int(r) for r in plan.rotations] != description["eval_keys"]["rotations"]):
            raise IntegrityError("the drone's compile of the Program disagrees with the "
                                 "server's (parameters or rotations differ)")
        p = plan.params
        say(f"making CKKS keys for {description['name']}: ring 2^{p.ring_dim.bit_length() - 1}, "
            f"depth {p.depth}, {len(plan.rotations)} rotation keys, {p.security_level}")
        t0 = time.perf_counter()
        with _KEYGEN_LOCK:
            ctx = execute.make_context(plan)
            keys = execute.make_keys(ctx, plan)
            parts = {"context": backend.context_to_bytes(ctx),
                     "public_key": backend.public_key_to_bytes(keys),
                     "eval_mult_keys": backend.eval_mult_keys_to_bytes(keys),
                     "rotation_keys": backend.rotation_keys_to_bytes(keys)}
        keygen = time.perf_counter() - t0
        say(f"keys made and serialised in {keygen:.1f} s")
        if secret_key_path is not None:
            backend.save_secret_key(keys, secret_key_path)
            say(f"secret key written to {secret_key_path} (mode 0600)")
        private, public = auth.keypair()
        header = json.dumps({"model": description["name"], "digest": description["digest"],
                             "x25519": public.hex()}).encode()
        sizes = {k: len(v) for k, v in parts.items()}
        envelope = [header, *parts.values()]
        total, pieces = seal_stream(Kind.KEYS, envelope)
        transcript = transcript_digest(pieces)
        say(f"uploading {total / 2**20:.1f} MiB of public evaluation keys "
            "(the secret key stays on the drone)")
        t0 = time.perf_counter()
        _, pieces = seal_stream(Kind.KEYS, envelope)
        http = client.signed("POST", "/v1/sessions", stream=(
            total, transcript.hex(), _chunks(pieces, total, progress)))
        resp = http.json()
        seconds = time.perf_counter() - t0
        del parts, envelope
        sid, token = resp["session_id"], resp["token"]
        server_public = bytes.fromhex(resp["server_x25519"])
        statement = identity.session_statement(
            transcript, sid, server_public, creds.name,
            http.request.headers[identity.NONCE_HEADER])
        if not identity.verify_session(creds.server_public_key, statement,
                                       bytes.fromhex(resp["server_signature"])):
            raise IntegrityError("the server's signature over the key exchange does not verify "
                                 "against the pinned server key: an active attacker, or a "
                                 "server this drone was not enrolled with")
        mac_key = auth.session_mac_key(auth.shared_secret(private, server_public), transcript,
                                       sid)
        if not auth.verify(mac_key, b"ciphernav/v2 session created",
                           transcript + sid.encode() + token.encode() + server_public,
                           bytes.fromhex(resp["confirm"])):
            raise IntegrityError("session confirmation failed: the server did not receive "
                                 "our exact keys, or the exchange was tampered with")
        upload = KeyUpload(keygen, total, seconds, sizes)
        return cls(client, description, program, plan, ctx, keys, sid, token, mac_key, upload)

    @property
    def _auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}", ROUTE_HEADER: self.session_id}

    def seal_observation(self, x: np.ndarray) -> bytes:
        """Encrypt an encoded observation into the next OBSERVATION envelope."""
        cts = execute.encrypt_input(self.ctx, self.plan, self.keys.public, x)
        self.seq += 1
        return seal(Kind.OBSERVATION, [backend.ciphertext_to_bytes(c) for c in cts],
                    seq=self.seq, key=self.mac_key, session_id=self.session_id)

    def post_observation(self, body: bytes) -> bytes:
        """Send a sealed observation; the raw ACTION envelope back."""
        return self.client.signed("POST", f"/v1/sessions/{self.session_id}/act", body,
                                  headers=self._auth).content

    def open_action(self, body: bytes) -> tuple[np.ndarray, dict[str, Any]]:
        """Authenticate and decrypt an ACTION envelope answering our latest observation."""
        try:
            msg = open_(body, Kind.ACTION, key=self.mac_key, session_id=self.session_id)
        except EnvelopeError as exc:
            raise IntegrityError(f"action rejected: {exc}") from exc
        if msg.seq != self.seq or not msg.parts:
            raise IntegrityError(f"action answers observation {msg.seq}, we sent {self.seq}")
        meta = json.loads(bytes(msg.parts[0]).decode())
        cts = [backend.ciphertext_from_bytes(p) for p in msg.parts[1:]]
        out = execute.decrypt_output(self.ctx, self.plan, self.keys.secret, cts)
        return np.asarray(out, dtype=np.float64), meta

    def act(self, obs: np.ndarray) -> StepResult:
        """One encrypted decision for a uint8 observation (retried as the module says; the
        time of failed tries counts as network time)."""
        x = encode_observation(obs, self.program.input_shape)
        start = time.perf_counter()
        for attempt in range(self.retries + 1):
            t0 = time.perf_counter()
            body = self.seal_observation(x)
            t1 = time.perf_counter()
            try:
                reply = self.post_observation(body)
                break
            except (ServerUnavailable, ServeError) as exc:
                retry = (isinstance(exc, ServerUnavailable)
                         or exc.status in RETRY_STATUSES)
                if not retry or attempt == self.retries:
                    raise
                time.sleep(self.retry_wait * 2**attempt)
        t2 = time.perf_counter()
        action, meta = self.open_action(reply)
        t3 = time.perf_counter()
        server = float(meta["server_seconds"])
        return StepResult(action, t1 - t0, max(0.0, t2 - start - (t1 - t0) - server), server,
                          t3 - t2, len(body), len(reply), attempt)

    def close(self) -> None:
        """Delete the session on the server (best effort: a vanished server is fine)."""
        try:
            self.client.signed("DELETE", f"/v1/sessions/{self.session_id}",
                               headers=self._auth)
        except (ServerUnavailable, ServeError):
            pass
