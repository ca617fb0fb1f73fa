"""Time added per decision and per session by signatures, body hashes and byte skeletons.

    python bench/security/overhead.py --json bench/results/security_overhead.json

On the shipped FHE-aware student at 128-bit security (ring 2^14): the server's start-up
learning of the byte skeletons (two throwaway key sets), then, on real-size bodies made by a
drone's keys, the median of `--repeats` timings of each step the security work adds:

- per decision, drone: SHA-256 of the observation body and the Ed25519 signature of the head
  (`identity.sign_request`); server: the head's check (`Gate.admit`: parse, clock, nonce,
  Ed25519 verification), the body's SHA-256 while streaming it, and the skeleton check of
  every input ciphertext;
- per session, drone: the upload transcript's SHA-256 (one pass over the pieces before
  sending), the head's signature and the check of the server's signature; server: the head's
  check, the body's SHA-256, the skeleton checks of the public, relinearisation and rotation
  keys, and the signature over the exchange.

Each figure is CPU work on this machine, measured one at a time with the load average
recorded (the machine may be shared); network and OpenFHE time are not included.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from starlette.requests import Request

from ciphernav.config import CKKSConfig, ServerConfig
from ciphernav.fhe import backend, execute
from ciphernav.provenance import write_json
from ciphernav.serve.drone.client import transcript_digest
from ciphernav.serve.server.gate import Gate
from ciphernav.serve.server.models import load_model, shipped_models_dir
from ciphernav.serve.wire import auth, identity
from ciphernav.serve.wire.envelope import Kind, seal, seal_stream
from ciphernav.serve.wire.identity import AllowList, DroneCredentials, ServerIdentity

MODEL = "student_fhe"


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def request_of(method: str, path: str, head: dict[str, str], length: int) -> Request:
    headers = [(k.encode(), v.encode()) for k, v in
               {**head, "content-length": str(length)}.items()]
    return Request({"type": "http", "method": method, "path": path, "raw_path": path.encode(),
                    "query_string": b"", "headers": headers, "scheme": "http",
                    "server": ("127.0.0.1", 8765), "root_path": ""})


def measure(repeats: int) -> dict[str, Any]:
    t0 = time.perf_counter()
    model = load_model(shipped_models_dir() / MODEL, CKKSConfig(), False, 0)
    learn_seconds = time.perf_counter() - t0
    plan = model.plan
    ctx = execute.make_context(plan)
    keys = execute.make_keys(ctx, plan)
    tag = ctx.key_tag(keys)
    parts = {"context": backend.context_to_bytes(ctx),
             "public_key": backend.public_key_to_bytes(keys),
             "eval_mult_keys": backend.eval_mult_keys_to_bytes(keys),
             "rotation_keys": backend.rotation_keys_to_bytes(keys)}
    x = np.random.default_rng(0).random(tuple(plan.program.input_shape))
    cts = [backend.ciphertext_to_bytes(c)
           for c in execute.encrypt_input(ctx, plan, keys.public, x)]
    server = ServerIdentity(*auth.identity_keypair())
    creds = DroneCredentials("D1", auth.identity_keypair()[0], server.public_key)
    gate = Gate(AllowList({"D1": creds.public_key}),
                ServerConfig(drone_requests_per_second=1e9, drone_request_burst=10**9))
    header = json.dumps({"model": model.name, "digest": model.digest,
                         "x25519": auth.keypair()[1].hex()}).encode()
    envelope = [header, *parts.values()]
    total, _ = seal_stream(Kind.KEYS, envelope)
    upload = b"".join(seal_stream(Kind.KEYS, envelope)[1])
    obs = seal(Kind.OBSERVATION, cts, seq=1, key=b"k" * 32, session_id="s" * 32)
    act_path, upload_path = "/v1/sessions/" + "s" * 32 + "/act", "/v1/sessions"

    def sign_obs() -> dict[str, str]:
        return identity.sign_request(creds, "POST", act_path,
                                     hashlib.sha256(obs).hexdigest(), len(obs), time.time())

    def admit(path: str, body: bytes, digest: str) -> None:
        head = identity.sign_request(creds, "POST", path, digest, len(body), time.time())
        request = request_of("POST", path, head, len(body))
        t = time.perf_counter()
        gate.admit(request)
        admit_times.append(time.perf_counter() - t)

    admit_times: list[float] = []
    obs_digest = hashlib.sha256(obs).hexdigest()
    for _ in range(repeats):
        admit(act_path, obs, obs_digest)
    step_admit = statistics.median(admit_times)
    admit_times.clear()
    upload_digest = hashlib.sha256(upload).hexdigest()
    for _ in range(repeats):
        admit(upload_path, upload, upload_digest)
    session_admit = statistics.median(admit_times)
    transcript = hashlib.sha256(upload).digest()
    statement = identity.session_statement(transcript, "s" * 32, b"x" * 32, "D1", "n" * 32)
    signature = identity.sign_session(server, statement)
    shapes = model.shapes
    per_step = {
        "drone_sha256_and_sign_seconds": median_seconds(sign_obs, repeats),
        "server_admit_head_seconds": step_admit,
        "server_body_sha256_seconds": median_seconds(lambda: hashlib.sha256(obs).digest(),
                                                     repeats),
        "server_ciphertext_skeletons_seconds": median_seconds(
            lambda: [shapes["ciphertext"].check(c, tag) for c in cts], repeats),
    }
    per_session = {
        "drone_transcript_sha256_seconds": median_seconds(
            lambda: transcript_digest(seal_stream(Kind.KEYS, envelope)[1]), max(3, repeats // 10)),
        "drone_sign_head_seconds": median_seconds(lambda: identity.sign_request(
            creds, "POST", upload_path, upload_digest, total, time.time()), repeats),
        "drone_verify_server_signature_seconds": median_seconds(
            lambda: identity.verify_session(server.public_key, statement, signature), repeats),
        "server_admit_head_seconds": session_admit,
        "server_body_sha256_seconds": median_seconds(lambda: hashlib.sha256(upload).digest(),
                                                     max(3, repeats // 10)),
        "server_key_skeletons_seconds": median_seconds(lambda: [
            shapes[k].check(parts[k], None if k == "public_key" else tag)
            for k in ("public_key", "eval_mult_keys", "rotation_keys")], max(3, repeats // 10)),
        "server_sign_exchange_seconds": median_seconds(
            lambda: identity.sign_session(server, statement), repeats),
    }
    return {
        "model": MODEL, "ckks": plan.params.to_dict(), "repeats": repeats,
        "observation_bytes": len(obs), "input_ciphertexts": len(cts), "upload_bytes": total,
        "per_step": {**per_step, "total_seconds": sum(per_step.values())},
        "per_session": {**per_session, "total_seconds": sum(per_session.values())},
        "server_start_up_skeleton_learning": {
            "load_model_seconds_including_compile_and_learning": learn_seconds,
            "skeletons": {k: {"bytes": s.length, "coefficient_arrays": len(s.arrays),
                              "tag_spans": len(s.tags), "pinned_bytes": s.pinned_bytes}
                          for k, s in shapes.items()}},
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, required=True)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    before = os.getloadavg()
    result = measure(args.repeats)
    result["load_average_before_after"] = [before, os.getloadavg()]
    path = write_json(args.json, result)
    print(json.dumps({"per_step": result["per_step"], "per_session": result["per_session"]},
                     indent=1))
    print(f"written {path}")


if __name__ == "__main__":
    main()
