"""Hostile requests against one `ciphernav serve` process on loopback, with its memory sampled.

    python bench/security/fuzz.py --json bench/results/security_fuzz.json --tiny CKKS_JSON

(CKKS_JSON: the CKKSConfig fields of the `insecure_ckks` fixture in tests/conftest.py, as JSON.)

One server process is started (and never restarted) serving `tiny`, a (1, 4, 6) Program on the
ring `--tiny` names (the tests' insecure ring: fast enough for thousands of key uploads), and,
with `--shipped-uploads N`, the shipped FHE-aware student at 128-bit security (ring 2^14,
347 MiB of evaluation keys per upload), for N key-upload attacks at full size. Drones are
enrolled in a temporary folder. The fuzzing drones then send `--requests` hostile requests of
the kinds in `KINDS` from `--workers` threads, in a seeded random order: random, truncated
and re-checksummed corruptions of every key part (structure bytes and coefficient bytes
apart, from a skeleton the attacker learns itself, as the server does), foreign-context keys
re-tagged, length fields made huge, observations corrupted and re-MACed by the session's own
drone, huge declared lengths, stalled and slow senders, mid-upload disconnects, unenrolled,
forged, replayed, stale and old-version requests. A key upload that only changed
coefficients is accepted (the server cannot tell it from honest keys: it only spoils its
uploader's results), so it is followed by an observation on that session (evaluating with
such keys must not crash the server) and deleted.

The server's resident memory is sampled every 50 ms from /proc throughout; the run checks
it stays below the stated bound (RSS after start-up plus `RSS_HEADROOM`), that the server
process is the same one at the end, and that an enrolled drone that opened a session
before the fuzz and decides every 3 s throughout it, and a fresh one after it, get the
plaintext oracle's actions (and,
with shipped uploads, two encrypted decisions of the shipped student at 128-bit on an
evaluation world's camera frames). The JSON
has every kind's count and status histogram, the totals, the memory figures, the server
log's disconnect and traceback counts, and the final checks.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import functools
import hashlib
import json
import shutil
import socket
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import httpx
import numpy as np

from ciphernav.bench.tiny import ring_label, tiny_ckks, tiny_program
from ciphernav.config import CKKSConfig
from ciphernav.fhe import backend, execute, plain
from ciphernav.fhe import compile as fcompile
from ciphernav.fhe import program as P
from ciphernav.provenance import write_json
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation
from ciphernav.serve.server.models import shipped_models_dir
from ciphernav.serve.server.process import ServerProcess
from ciphernav.serve.wire import auth
from ciphernav.serve.wire.envelope import Kind, open_, seal
from ciphernav.serve.wire.identity import DroneCredentials, enrol, sign_request
from ciphernav.serve.wire.shapes import Skeleton
from ciphernav.sim.evaluation import evaluation_seed
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

GIB = 2**30
#: the stated memory bound over the server's RSS after start-up: one 128-bit key upload being
#: parsed (its 363 MB body, OpenFHE's copy, the parsed keys: about 1.1 GB) plus slack
RSS_HEADROOM = 2 * GIB
PARTS = ("header", "context", "public_key", "eval_mult_keys", "rotation_keys")
KEY_PARTS = PARTS[2:]
SHIPPED = "student_fhe"
#: |encrypted - plaintext| allowed: the service tests' bound on the test ring, and for the
#: shipped student 50x its published flights' largest difference (bench/results/demo.json,
#: fly_fhe_student.json: 1.2e-5 and 2.0e-5)
TINY_ATOL, SHIPPED_ATOL = 1e-4, 1e-3


# -- materials ------------------------------------------------------------------------------
@dataclasses.dataclass
class KeyMaterial:
    """One key pair's upload parts for a model, the skeletons an attacker learns from two
    such sets, and what it needs to use a session it opens with them."""

    model: dict[str, Any]
    plan: Any
    ctx: backend.Context
    keys: backend.Keys
    parts: dict[str, bytes]
    skeletons: dict[str, Skeleton]


def _serialise(ctx: backend.Context, plan: Any) -> tuple[backend.Keys, dict[str, bytes]]:
    keys = execute.make_keys(ctx, plan)
    parts = {"context": backend.context_to_bytes(ctx),
             "public_key": backend.public_key_to_bytes(keys),
             "eval_mult_keys": backend.eval_mult_keys_to_bytes(keys),
             "rotation_keys": backend.rotation_keys_to_bytes(keys)}
    backend.clear_eval_keys(ctx.cc)
    return keys, parts


def key_material(client: NavClient, name: str) -> KeyMaterial:
    description = client.describe(name)
    plan = fcompile.compile(client.program(description))
    ctx = execute.make_context(plan)
    keys, parts = _serialise(ctx, plan)
    other, second = _serialise(ctx, plan)
    zero = np.zeros(tuple(plan.program.input_shape))
    for k, sample in ((keys, parts), (other, second)):
        sample["ciphertext"] = backend.ciphertext_to_bytes(
            execute.encrypt_input(ctx, plan, k.public, zero)[0])
    tags = (ctx.key_tag(keys), ctx.key_tag(other))
    skeletons = {k: Skeleton.learn(k, parts[k], second[k], ring_dim=plan.params.ring_dim,
                                   tags=tags, checksum=backend.CHECKSUM_SPAN)
                 for k in (*KEY_PARTS, "ciphertext")}
    del parts["ciphertext"]
    return KeyMaterial(description, plan, ctx, keys, parts, skeletons)


def foreign_rotation_keys(m: KeyMaterial, shift: int) -> bytes:
    """Rotation keys of a context `shift` levels deeper (same ring), re-tagged to `m`'s."""
    params = dataclasses.replace(m.plan.params, depth=m.plan.params.depth + shift)
    fctx = backend.Context.create(params)
    fkeys = fctx.keygen()
    fctx.rotation_keygen(fkeys, m.plan.rotations)
    ftag, tag = fctx.key_tag(fkeys), m.ctx.key_tag(m.keys)
    raw = backend.ofhe.SerializeEvalAutomorphismKeyString(backend.ofhe.BINARY, ftag)
    backend.clear_eval_keys(fctx.cc)
    return backend.wrap_payload("rotation_keys", raw.replace(ftag.encode(), tag.encode()))


def structure_offset(sk: Skeleton, rng: np.random.Generator) -> int:
    """A random byte the skeleton pins (structure), past the wrapper's header."""
    off, ref = sk.pinned[int(rng.integers(1, len(sk.pinned)))]
    return off + int(rng.integers(0, len(ref)))


def coefficient_offset(sk: Skeleton, rng: np.random.Generator) -> int:
    return sk.arrays[int(rng.integers(0, len(sk.arrays)))] + int(rng.integers(0, 8 * sk.ring_dim))


def rewrap(kind: str, data: bytes | bytearray) -> bytes:
    """A wrapped serialisation with its checksum recomputed over the (altered) payload."""
    return backend.wrap_payload(kind, bytes(data[backend.CHECKSUM_SPAN[1]:]))


# -- sending --------------------------------------------------------------------------------
@dataclasses.dataclass
class Outcome:
    kind: str
    status: str


class Fuzzer:
    """The hostile drones' side: signed (or deliberately not) requests to one server."""

    def __init__(self, srv: ServerProcess, creds: dict[str, DroneCredentials],
                 stranger: DroneCredentials) -> None:
        self.srv = srv
        self.url = urlparse(srv.url)
        self.creds = creds
        self.stranger = stranger
        self.local = threading.local()

    def http(self) -> httpx.Client:
        if not hasattr(self.local, "http"):
            self.local.http = httpx.Client(base_url=self.srv.url, timeout=120)
        return self.local.http

    def signed(self, creds: DroneCredentials, method: str, path: str, body: bytes = b"",
               token: str | None = None, now: float | None = None) -> httpx.Response:
        head = sign_request(creds, method, path, hashlib.sha256(body).hexdigest(), len(body),
                            time.time() if now is None else now)
        bearer = {"Authorization": f"Bearer {token}"} if token else {}
        return self.http().request(method, path, content=body, headers={**head, **bearer})

    def raw(self, head: dict[str, str], declared: int, body: bytes = b"", *,
            trickle: float = 0.0, hang_up: bool = False) -> str:
        """A POST /v1/sessions over a bare socket declaring `declared` bytes and sending only
        `body` (one byte every `trickle` seconds if set); the status, or what happened."""
        with socket.create_connection((self.url.hostname, self.url.port), timeout=60) as sock:
            lines = ["POST /v1/sessions HTTP/1.1", f"Host: {self.url.netloc}",
                     f"Content-Length: {declared}", *(f"{k}: {v}" for k, v in head.items()),
                     "", ""]
            sock.sendall("\r\n".join(lines).encode())
            try:
                if trickle:
                    for b in body:
                        sock.sendall(bytes([b]))
                        time.sleep(trickle)
                else:
                    sock.sendall(body)
            except OSError:  # the server answered and closed while we were sending
                pass
            if hang_up:
                return "disconnected"
            try:
                answer = sock.recv(4096).split()
            except OSError as exc:
                return f"transport_error:{type(exc).__name__}"
        return answer[1].decode() if len(answer) > 1 else "no_answer"


def upload_body(m: KeyMaterial, parts: dict[str, bytes], header: dict[str, str] | None = None
                ) -> bytes:
    head = header or {"model": m.model["name"], "digest": m.model["digest"],
                      "x25519": "11" * 32}
    return seal(Kind.KEYS, [json.dumps(head).encode(), *parts.values()])


@dataclasses.dataclass
class Worker:
    """One fuzzing drone: its key material (its own key pair, so accepted uploads of it do
    not collide with another worker's), its live session, and its random stream."""

    name: str
    material: KeyMaterial
    session: DroneSession
    rng: np.random.Generator


def accepted_upload(fz: Fuzzer, w: Worker, parts: dict[str, bytes], kind: str) -> list[Outcome]:
    """Upload `parts` with a real X25519 value; if accepted, act once on it and delete it."""
    private, public = auth.keypair()
    m = w.material
    body = upload_body(m, parts, {"model": m.model["name"], "digest": m.model["digest"],
                                  "x25519": public.hex()})
    resp = fz.signed(fz.creds[w.name], "POST", "/v1/sessions", body)
    out = [Outcome(kind, str(resp.status_code))]
    if resp.status_code != 201:
        return out
    r = resp.json()
    sid = r["session_id"]
    key = auth.session_mac_key(auth.shared_secret(private, bytes.fromhex(r["server_x25519"])),
                               hashlib.sha256(body).digest(), sid)
    x = np.zeros(m.plan.program.input_shape)
    cts = execute.encrypt_input(m.ctx, m.plan, m.keys.public, x)
    obs = seal(Kind.OBSERVATION, [backend.ciphertext_to_bytes(c) for c in cts], seq=1, key=key,
               session_id=sid)
    act = fz.signed(fz.creds[w.name], "POST", f"/v1/sessions/{sid}/act", obs, r["token"])
    out.append(Outcome("act_on_accepted_keys", str(act.status_code)))
    fz.signed(fz.creds[w.name], "DELETE", f"/v1/sessions/{sid}", token=r["token"])
    return out


def corrupt_part(fz: Fuzzer, w: Worker, part: str, how: str) -> list[Outcome]:
    m, rng = w.material, w.rng
    parts = dict(m.parts)
    kind = f"{how}:{part}"
    if part == "header":
        head = {"model": m.model["name"], "digest": m.model["digest"], "x25519": "11" * 32,
                **({"secret_key": "00"} if how == "flip_structure" else {})}
        text = bytearray(json.dumps(head).encode())
        if how != "flip_structure":
            text[int(rng.integers(0, len(text)))] ^= int(rng.integers(1, 256))
        body = seal(Kind.KEYS, [bytes(text), *parts.values()])
        return [Outcome(kind, str(fz.signed(fz.creds[w.name], "POST", "/v1/sessions",
                                            body).status_code))]
    data = bytearray(parts[part])
    if how == "truncate":
        cut = int(rng.integers(backend.CHECKSUM_SPAN[1], len(data)))
        parts[part] = rewrap(part, data[:cut])
    elif how == "flip_random":
        data[int(rng.integers(backend.CHECKSUM_SPAN[1], len(data)))] ^= int(rng.integers(1, 256))
        parts[part] = rewrap(part, data)
    elif how == "flip_structure" and part != "context":
        data[structure_offset(m.skeletons[part], rng)] ^= int(rng.integers(1, 256))
        parts[part] = rewrap(part, data)
    elif how == "flip_structure":
        data[int(rng.integers(backend.CHECKSUM_SPAN[1], len(data)))] ^= int(rng.integers(1, 256))
        parts[part] = rewrap(part, data)
    elif how == "flip_coefficient":
        data[coefficient_offset(m.skeletons[part], rng)] ^= int(rng.integers(1, 256))
        parts[part] = rewrap(part, data)
    elif how == "length_field":
        sk = m.skeletons[part]
        at = sk.arrays[int(rng.integers(0, len(sk.arrays)))] - 8
        data[at:at + 8] = int(rng.integers(2**33, 2**62)).to_bytes(8, "little")
        parts[part] = rewrap(part, data)
    return accepted_upload(fz, w, parts, kind)


def corrupt_observation(fz: Fuzzer, w: Worker, how: str) -> list[Outcome]:
    s, rng = w.session, w.rng
    x = encode_observation(rng.integers(0, 256, s.program.input_shape).astype(np.uint8),
                           s.program.input_shape)
    cts = [bytearray(backend.ciphertext_to_bytes(c))
           for c in execute.encrypt_input(s.ctx, s.plan, s.keys.public, x)]
    ct = cts[0]
    if how == "truncate":
        cts[0] = bytearray(rewrap("ciphertext", ct[:int(rng.integers(backend.CHECKSUM_SPAN[1],
                                                                      len(ct)))]))
    elif how == "flip_random":
        ct[int(rng.integers(backend.CHECKSUM_SPAN[1], len(ct)))] ^= int(rng.integers(1, 256))
        cts[0] = bytearray(rewrap("ciphertext", ct))
    elif how == "flip_structure":
        ct[structure_offset(w.material.skeletons["ciphertext"], rng)] ^= int(rng.integers(1, 256))
        cts[0] = bytearray(rewrap("ciphertext", ct))
    s.seq += 1
    if how == "random_body":
        body = rng.integers(0, 256, int(rng.integers(0, 8192))).astype(np.uint8).tobytes()
    elif how == "bad_mac":
        body = bytearray(seal(Kind.OBSERVATION, [bytes(c) for c in cts], seq=s.seq,
                              key=s.mac_key, session_id=s.session_id))
        body[int(rng.integers(0, len(body)))] ^= 1
        body = bytes(body)
    elif how == "replay":  # an earlier sequence number (0 was never valid)
        body = seal(Kind.OBSERVATION, [bytes(c) for c in cts], seq=s.seq - 1, key=s.mac_key,
                    session_id=s.session_id)
    else:
        body = seal(Kind.OBSERVATION, [bytes(c) for c in cts], seq=s.seq, key=s.mac_key,
                    session_id=s.session_id)
    path = f"/v1/sessions/{s.session_id}/act"
    resp = fz.signed(fz.creds[w.name], "POST", path, body, s.token)
    if resp.status_code == 200:  # a coefficient-only change: a wrong but authentic answer
        open_(resp.content, Kind.ACTION, key=s.mac_key, session_id=s.session_id)
    return [Outcome(f"observation_{how}", str(resp.status_code))]


def gate_attack(fz: Fuzzer, w: Worker, how: str) -> list[Outcome]:
    body = w.rng.bytes(int(w.rng.integers(0, 2048)))
    creds = fz.creds[w.name]
    if how == "unenrolled":
        status = fz.signed(fz.stranger, "POST", "/v1/sessions", body).status_code
    elif how == "forged_signature":
        forged = DroneCredentials(w.name, auth.identity_keypair()[0], creds.server_public_key)
        status = fz.signed(forged, "POST", "/v1/sessions", body).status_code
    elif how == "stale":
        status = fz.signed(creds, "POST", "/v1/sessions", body,
                           now=time.time() - 3600).status_code
    elif how == "replayed_head":
        head = sign_request(creds, "POST", "/v1/sessions", hashlib.sha256(body).hexdigest(),
                            len(body), time.time())
        fz.http().post("/v1/sessions", content=body, headers=head)
        status = fz.http().post("/v1/sessions", content=body, headers=head).status_code
    elif how == "old_client":
        status = fz.http().post("/v1/sessions", content=body).status_code
    elif how == "stolen_token":
        s = w.session
        status = fz.signed(creds, "POST", f"/v1/sessions/{s.session_id}/act", body,
                           token=auth.new_token()).status_code
    else:  # random_upload
        status = fz.signed(creds, "POST", "/v1/sessions", body).status_code
    return [Outcome(how, str(status))]


def length_attack(fz: Fuzzer, w: Worker, how: str) -> list[Outcome]:
    creds = fz.creds[w.name]
    if how == "huge_declared_over_cap":
        declared = int(w.rng.integers(4 * GIB, 2**50))
        return [Outcome(how, fz.raw(sign_request(creds, "POST", "/v1/sessions", "0" * 64,
                                                 declared, time.time()), declared))]
    if how == "unenrolled_huge_declared":
        declared = 2 * GIB
        return [Outcome(how, fz.raw(sign_request(fz.stranger, "POST", "/v1/sessions",
                                                 "0" * 64, declared, time.time()), declared))]
    declared = int(w.rng.integers(2**20, 2 * GIB))
    head = sign_request(creds, "POST", "/v1/sessions", "0" * 64, declared, time.time())
    if how == "stalled_sender":
        return [Outcome(how, fz.raw(head, declared, b"CNAV\x02"))]
    if how == "slow_sender":  # a byte every 0.5 s: never idle for 1 s, far too slow overall
        head = sign_request(creds, "POST", "/v1/sessions", "0" * 64, 2**20, time.time())
        return [Outcome(how, fz.raw(head, 2**20, b"CNAV\x02" * 8, trickle=0.5))]
    return [Outcome(how, fz.raw(head, declared, w.rng.bytes(int(w.rng.integers(1, 2**20))),
                                hang_up=True))]


#: kind -> (weight, runner); weights are shares of the requests
KINDS: dict[str, tuple[float, Callable[[Fuzzer, Worker], list[Outcome]]]] = {
    **{f"{how}:{part}": (0.03, lambda fz, w, p=part, h=how: corrupt_part(fz, w, p, h))
       for part in PARTS for how in ("flip_random", "flip_structure", "truncate")
       if not (part == "header" and how == "truncate")},
    **{f"{how}:{part}": (0.025, lambda fz, w, p=part, h=how: corrupt_part(fz, w, p, h))
       for part in KEY_PARTS for how in ("flip_coefficient", "length_field")},
    **{f"observation_{how}": (0.03, lambda fz, w, h=how: corrupt_observation(fz, w, h))
       for how in ("flip_random", "flip_structure", "truncate", "random_body", "bad_mac",
                   "replay")},
    **{how: (0.03, lambda fz, w, h=how: gate_attack(fz, w, h))
       for how in ("unenrolled", "forged_signature", "stale", "replayed_head", "old_client",
                   "stolen_token", "random_upload")},
    **{how: (weight, lambda fz, w, h=how: length_attack(fz, w, h))
       for how, weight in (("huge_declared_over_cap", 0.02), ("unenrolled_huge_declared", 0.01),
                           ("stalled_sender", 0.004), ("slow_sender", 0.0015),
                           ("disconnect_mid_upload", 0.01))},
}


def foreign_kind(fz: Fuzzer, w: Worker, foreign: dict[int, bytes]) -> list[Outcome]:
    shift = int(w.rng.choice(sorted(foreign)))
    return accepted_upload(fz, w, {**w.material.parts, "rotation_keys": foreign[shift]},
                           f"foreign_context_rotation_keys(depth{shift:+d})")


# -- memory ---------------------------------------------------------------------------------
class RSSSampler(threading.Thread):
    """The server's VmRSS every `period` seconds until stopped."""

    def __init__(self, pid: int, period: float = 0.05) -> None:
        super().__init__(daemon=True)
        self.pid, self.period = pid, period
        self.samples: list[tuple[float, int]] = []
        self.halt = threading.Event()

    def rss(self) -> int:
        for line in Path(f"/proc/{self.pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
        raise RuntimeError("no VmRSS for the server")

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.halt.wait(self.period):
            self.samples.append((time.monotonic() - t0, self.rss()))


def check_actions(session: DroneSession, frames: list[np.ndarray], atol: float
                  ) -> dict[str, Any]:
    """Largest |encrypted - plaintext| over one decision per frame, and whether it is within
    `atol`."""
    worst = 0.0
    for obs in frames:
        want = plain.run(session.program, encode_observation(obs, obs.shape)).output
        worst = max(worst, float(np.max(np.abs(session.act(obs).action - want))))
    return {"decisions": len(frames), "max_abs_action_diff": worst, "atol": atol,
            "correct": worst <= atol}


def attempt(fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
    """`fn()`, or what went wrong (a final check must not lose the run's figures)."""
    try:
        return fn()
    except Exception as exc:  # noqa: BLE001 - recorded in the results
        return {"correct": False, "error": f"{type(exc).__name__}: {exc}"}


class Bystander(threading.Thread):
    """An honest enrolled drone deciding every `period` seconds while the fuzz runs."""

    def __init__(self, session: DroneSession, period: float = 3.0) -> None:
        super().__init__(daemon=True)
        self.session, self.period = session, period
        self.halt = threading.Event()
        self.checks: list[dict[str, Any]] = []

    def run(self) -> None:
        k = 0
        while not self.halt.wait(self.period):
            k += 1
            frames = random_frames((1, 4, 6), 1, 1000 + k)
            self.checks.append(attempt(functools.partial(check_actions, self.session, frames,
                                                         TINY_ATOL)))

    def summary(self) -> dict[str, Any]:
        good = [c for c in self.checks if c.get("correct")]
        return {"decisions": len(self.checks), "correct": len(good),
                "max_abs_action_diff": max((c["max_abs_action_diff"] for c in good),
                                           default=None),
                "errors": [c["error"] for c in self.checks if "error" in c][:5]}


def random_frames(shape: tuple[int, ...], n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, shape).astype(np.uint8) for _ in range(n)]


def camera_frames(n: int, seed: int) -> list[np.ndarray]:
    """Camera stacks from an evaluation world (the shipped student's inputs are calibrated on
    such frames; uniform noise drives its polynomials out of their intervals)."""
    env = ObstacleNavEnv(None)
    obs, _ = env.reset(seed=evaluation_seed(seed, 0))
    frames = [obs]
    while len(frames) < n:
        obs, *_ = env.step(np.zeros(2, np.float32))
        frames.append(obs)
    return frames


# -- the run --------------------------------------------------------------------------------
def build_models(folder: Path, shipped: bool, tiny: CKKSConfig) -> Path:
    models = folder / "models"
    program = tiny_program(0)
    fcompile.compile(program, tiny)
    P.save(program, models / "tiny")
    if shipped:
        shutil.copytree(shipped_models_dir() / SHIPPED, models / SHIPPED)
    return models


def shipped_attacks(fz: Fuzzer, w: Worker, n: int) -> list[Outcome]:
    """`n` key-upload attacks at 128-bit on the shipped student, one at a time."""
    hows = ["flip_structure", "flip_random", "truncate", "length_field", "flip_coefficient"]
    out: list[Outcome] = []
    foreign = foreign_rotation_keys(w.material, -1)
    for i in range(n):
        if i % 6 == 5:
            got = accepted_upload(fz, w, {**w.material.parts, "rotation_keys": foreign},
                                  "foreign_context_rotation_keys(depth-1)")
        else:
            part = KEY_PARTS[i % 3] if hows[i % 5] != "length_field" else "rotation_keys"
            got = corrupt_part(fz, w, part, hows[i % 5])
        out += [Outcome(f"shipped128:{o.kind}", o.status) for o in got]
    return out


def run(args: argparse.Namespace) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix="ciphernav-fuzz-"))
    models = build_models(tmp, args.shipped_uploads > 0, args.tiny)
    drones = tmp / "drones.json"
    names = ["bystander", *(f"fuzz{i}" for i in range(args.workers)), "shipped"]
    creds = {n: DroneCredentials.load(enrol(n, drones, tmp / "drones").credentials_path)
             for n in names}
    stranger = DroneCredentials("intruder", auth.identity_keypair()[0],
                                creds["bystander"].server_public_key)
    srv = ServerProcess(models, drones=drones, threads=args.threads, log_path=tmp / "server.log",
                        extra_args=["--allow-insecure-params", "--drone-rate", "100000",
                                    "--drone-burst", "100000", "--read-idle-seconds", "1",
                                    "--max-sessions", "64", "--max-sessions-per-drone", "8"])
    srv.start()
    assert srv.proc is not None
    pid = srv.proc.pid
    sampler = RSSSampler(pid)
    start_rss = sampler.rss()
    sampler.start()
    try:
        result = fuzz(args, srv, creds, stranger, sampler)
    finally:
        sampler.halt.set()
        sampler.join()
        alive = srv.proc.poll() is None
        srv.stop()
    log = (tmp / "server.log").read_text(errors="replace")
    peak = max(r for _, r in sampler.samples)
    bound = start_rss + RSS_HEADROOM
    series = sampler.samples[:: max(1, len(sampler.samples) // 400)]
    shutil.rmtree(tmp, ignore_errors=True)
    return {**result, "server_pid_unchanged_and_alive_at_end": alive,
            "rss_bytes": {"after_start_up": start_rss, "peak": peak, "bound": bound,
                          "bound_rule": "RSS after start-up + 2 GiB",
                          "within_bound": peak <= bound, "samples": len(sampler.samples),
                          "series_seconds_bytes": series},
            "server_log": {"client_disconnected_lines": log.count("client disconnected after"),
                           "tracebacks": log.count("Traceback"),
                           "segfaults": log.lower().count("segmentation")}}


def fuzz(args: argparse.Namespace, srv: ServerProcess, creds: dict[str, DroneCredentials],
         stranger: DroneCredentials, sampler: RSSSampler) -> dict[str, Any]:
    t0 = time.monotonic()
    bystander = DroneSession.open(NavClient(srv.url, credentials=creds["bystander"]), "tiny")
    before = check_actions(bystander, random_frames((1, 4, 6), 1, 0), TINY_ATOL)
    fz = Fuzzer(srv, creds, stranger)
    flying = Bystander(bystander)
    flying.start()
    workers = []
    for i in range(args.workers):
        name = f"fuzz{i}"
        client = NavClient(srv.url, credentials=creds[name])
        workers.append(Worker(name, key_material(client, "tiny"),
                              DroneSession.open(client, "tiny"),
                              np.random.default_rng(args.seed + 1 + i)))
    foreign = {s: foreign_rotation_keys(workers[0].material, s) for s in (-1, 1)}
    kinds = list(KINDS) + ["foreign"]
    weights = np.asarray([KINDS[k][0] for k in KINDS] + [0.03])
    order = np.random.default_rng(args.seed).choice(len(kinds), size=args.requests,
                                                    p=weights / weights.sum())
    outcomes: list[Outcome] = []
    lock = threading.Lock()

    def one(i: int, k: int) -> None:
        w = workers[i % len(workers)]
        kind = kinds[k]
        try:
            got = foreign_kind(fz, w, foreign) if kind == "foreign" else KINDS[kind][1](fz, w)
        except (httpx.TransportError, OSError) as exc:
            got = [Outcome(kind, f"transport_error:{type(exc).__name__}")]
        with lock:
            outcomes.extend(got)

    # a worker owns its session and key pair: its requests run one after another
    def lane(j: int) -> None:
        for i in range(j, args.requests, args.workers):
            one(i, int(order[i]))

    with ThreadPoolExecutor(args.workers) as pool:
        list(pool.map(lane, range(args.workers)))
    fuzz_seconds = time.monotonic() - t0
    flying.halt.set()
    flying.join()
    shipped_out: list[Outcome] = []
    shipped_check: dict[str, Any] = {}
    if args.shipped_uploads:
        client = NavClient(srv.url, credentials=creds["shipped"])
        w = Worker("shipped", key_material(client, SHIPPED), bystander,
                   np.random.default_rng(args.seed + 99))
        shipped_out = shipped_attacks(fz, w, args.shipped_uploads)
        shipped_check = attempt(lambda: check_actions(
            DroneSession.open(client, SHIPPED), camera_frames(2, 7), SHIPPED_ATOL))
    after = {"bystander_before": before, "bystander_during": flying.summary(),
             "bystander_after": attempt(lambda: check_actions(
                 bystander, random_frames((1, 4, 6), 3, 1), TINY_ATOL)),
             "fresh_session_after": attempt(lambda: check_actions(
                 DroneSession.open(NavClient(srv.url, credentials=creds["fuzz0"]), "tiny"),
                 random_frames((1, 4, 6), 3, 2), TINY_ATOL))}
    return summarise(outcomes, shipped_out, fuzz_seconds, after, shipped_check, args)


def summarise(outcomes: list[Outcome], shipped: list[Outcome], seconds: float,
              after: dict[str, Any], shipped_check: dict[str, Any],
              args: argparse.Namespace) -> dict[str, Any]:
    every = outcomes + shipped
    by_kind: dict[str, collections.Counter[str]] = collections.defaultdict(collections.Counter)
    for o in every:
        by_kind[o.kind][o.status] += 1
    statuses = collections.Counter(o.status for o in every)
    server_errors = sum(n for s, n in statuses.items() if s.isdigit() and int(s) >= 500)
    return {
        "requests": len(every), "requests_insecure_ring": len(outcomes),
        "requests_shipped_128bit": len(shipped), "workers": args.workers, "seed": args.seed,
        "fuzz_seconds_insecure_ring": seconds,
        "rings": {"tiny": ring_label(args.tiny),
                  SHIPPED: "ring 2^14, HEStd_128_classic (shipped)"},
        "status_histogram": dict(sorted(statuses.items())),
        "server_errors_5xx": server_errors,
        "kinds": {k: dict(sorted(c.items())) for k, c in sorted(by_kind.items())},
        "after_fuzz": after, "shipped_session_after_fuzz": shipped_check,
        "notes": ("2xx only where the attacker changed coefficient bytes (or nothing the "
                  "server can check): such keys and ciphertexts are indistinguishable from "
                  "honest ones without the secret key and spoil only their sender's results; "
                  "each accepted upload was acted on once (act_on_accepted_keys) and deleted."),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, required=True, help="write the figures here")
    parser.add_argument("--requests", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=6)
    parser.add_argument("--threads", type=int, default=2, help="server OpenMP threads")
    parser.add_argument("--shipped-uploads", type=int, default=0,
                        help="key-upload attacks on the shipped student at 128-bit")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--tiny", type=tiny_ckks, required=True, metavar="CKKS_JSON",
                        help="the tiny Program's ring: the tests' insecure_ckks fixture's "
                        "CKKSConfig fields (fast enough for thousands of key uploads)")
    args = parser.parse_args()
    result = run(args)
    path = write_json(args.json, result)
    print(json.dumps({k: result[k] for k in ("requests", "status_histogram",
                                              "server_errors_5xx")}))
    print(f"peak RSS {result['rss_bytes']['peak'] / 2**20:.0f} MiB (bound "
          f"{result['rss_bytes']['bound'] / 2**20:.0f} MiB); written {path}")


if __name__ == "__main__":
    main()
