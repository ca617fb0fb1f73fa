"""Attacks on the service, one test per class: crafted and foreign keys, memory chosen by the
client, slow and vanishing senders, unenrolled and impersonated drones, an active attacker at
session creation, stolen tokens keeping sessions alive, per-drone caps and old clients.

The crash and allocation cases run against a real server process (`hostile`), whose health
and resident memory are checked after each; the rest through FastAPI's TestClient.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import socket
import time
from pathlib import Path
from urllib.parse import urlparse

import httpx
import numpy as np
import pytest

from ciphernav.fhe import backend
from ciphernav.serve.drone.client import DroneSession, IntegrityError, NavClient
from ciphernav.serve.server.process import ServerProcess
from ciphernav.serve.wire import auth
from ciphernav.serve.wire.envelope import Kind, seal
from ciphernav.serve.wire.errors import ServeError
from ciphernav.serve.wire.identity import DroneCredentials, sign_request

GIB = 2**30
#: resident memory a refused hostile request may leave behind in the server
RSS_SLACK = 64 * 2**20


def fresh_parts(session: DroneSession, depth_shift: int = 0) -> dict[str, bytes]:
    """A new key pair's upload for `session`'s model; with `depth_shift`, its rotation keys
    come from a context of another depth (same ring), re-tagged to the new public key: the
    crafted keys that crashed the server in their first rotation."""
    ctx, plan = session.ctx, session.plan
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, plan.rotations)
    tag = ctx.key_tag(keys)
    parts = {"context": backend.context_to_bytes(ctx),
             "public_key": backend.public_key_to_bytes(keys),
             "eval_mult_keys": backend.eval_mult_keys_to_bytes(keys),
             "rotation_keys": backend.rotation_keys_to_bytes(keys)}
    if depth_shift:
        params = dataclasses.replace(plan.params, depth=plan.params.depth + depth_shift)
        fctx = backend.Context.create(params)
        fkeys = fctx.keygen()
        fctx.rotation_keygen(fkeys, plan.rotations)
        ftag = fctx.key_tag(fkeys)
        raw = backend.ofhe.SerializeEvalAutomorphismKeyString(backend.ofhe.BINARY, ftag)
        parts["rotation_keys"] = backend.wrap_payload("rotation_keys",
                                                      raw.replace(ftag.encode(), tag.encode()))
    backend.clear_eval_keys(ctx.cc)
    return parts


def keys_body(session: DroneSession, parts: dict[str, bytes]) -> bytes:
    header = json.dumps({"model": session.description["name"],
                         "digest": session.description["digest"], "x25519": "11" * 32})
    return seal(Kind.KEYS, [header.encode(), *parts.values()])


def signed_post(http, creds: DroneCredentials, path: str, body: bytes,
                token: str | None = None) -> httpx.Response:
    head = sign_request(creds, "POST", path, hashlib.sha256(body).hexdigest(), len(body),
                        time.time())
    auth = {"Authorization": f"Bearer {token}"} if token else {}
    return http.post(path, content=body, headers={**head, **auth})


def error(resp: httpx.Response) -> tuple[int, str, str]:
    err = resp.json()["error"]
    return resp.status_code, err["code"], err["message"]


# -- a real server process --------------------------------------------------------------------
@pytest.fixture(scope="module")
def hostile(models_dir, enrolled, tmp_path_factory):
    log = tmp_path_factory.mktemp("hostile") / "server.log"
    args = ["--allow-insecure-params", "--drone-rate", "10000", "--drone-burst", "10000",
            "--read-idle-seconds", "1"]
    with ServerProcess(models_dir, drones=enrolled.drones, extra_args=args, threads=1,
                       log_path=log) as srv:
        yield srv


def rss(srv: ServerProcess) -> int:
    assert srv.proc is not None
    for line in Path(f"/proc/{srv.proc.pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024
    raise AssertionError("no VmRSS")


def raw_request(srv: ServerProcess, head: dict[str, str], path: str, declared: int,
                body: bytes = b"", hang_up: bool = False, timeout: float = 30.0) -> int | None:
    """POST with `declared` Content-Length, sending only `body`; the status (None after
    `hang_up`, which closes the connection without reading an answer)."""
    url = urlparse(srv.url)
    with socket.create_connection((url.hostname, url.port), timeout=timeout) as sock:
        lines = [f"POST {path} HTTP/1.1", f"Host: {url.netloc}", f"Content-Length: {declared}",
                 *(f"{k}: {v}" for k, v in head.items()), "", ""]
        sock.sendall("\r\n".join(lines).encode() + body)
        if hang_up:
            return None
        answer = sock.recv(4096).decode(errors="replace")
    return int(answer.split()[1])


def head_for(creds: DroneCredentials, path: str, declared: int) -> dict[str, str]:
    return sign_request(creds, "POST", path, "0" * 64, declared, time.time())


def test_foreign_context_rotation_keys_are_refused_and_the_server_survives(
        hostile, enrolled, check_actions):
    client = NavClient(hostile.url, credentials=enrolled.creds["D1"])
    bystander = DroneSession.open(client, "tiny")
    before = rss(hostile)
    with httpx.Client(base_url=hostile.url, timeout=60) as http:
        for shift in (-1, 1):  # in-process, -1 segfaulted in the first rotation, +1 hung
            body = keys_body(bystander, fresh_parts(bystander, shift))
            status, code, message = error(signed_post(http, enrolled.creds["D2"],
                                                      "/v1/sessions", body))
            assert (status, code) == (400, "bad_eval_keys") and "rotation_keys" in message
        # a checksum-valid rotation key set whose first coefficient count says 2^40 words
        parts = fresh_parts(bystander)
        payload = bytearray(parts["rotation_keys"][backend.CHECKSUM_SPAN[1]:])
        at = payload.find((4096).to_bytes(8, "little"))
        payload[at:at + 8] = (2**40).to_bytes(8, "little")
        parts["rotation_keys"] = backend.wrap_payload("rotation_keys", bytes(payload))
        status, code, message = error(signed_post(http, enrolled.creds["D2"], "/v1/sessions",
                                                  keys_body(bystander, parts)))
        assert (status, code) == (400, "bad_eval_keys") and "structure differs" in message
    assert hostile.proc is not None and hostile.proc.poll() is None
    assert client.health()["status"] == "ok"
    check_actions(bystander, 2, 0)
    assert rss(hostile) - before < RSS_SLACK
    bystander.close()


def test_declared_lengths_allocate_nothing_and_slow_senders_time_out(hostile, enrolled):
    creds = enrolled.creds
    before = rss(hostile)
    # over the endpoint's cap: 413 before a byte of body
    assert raw_request(hostile, head_for(creds["D1"], "/v1/sessions", 5 * GIB),
                       "/v1/sessions", 5 * GIB) == 413
    # an unenrolled drone declaring 2 GiB: 403 before a byte of body
    stranger = DroneCredentials("X9", auth.identity_keypair()[0],
                                creds["D1"].server_public_key)
    assert raw_request(hostile, head_for(stranger, "/v1/sessions", 2 * GIB), "/v1/sessions",
                       2 * GIB) == 403
    # under the cap, then silence: 408 after the idle time, memory untouched
    t0 = time.monotonic()
    assert raw_request(hostile, head_for(creds["D1"], "/v1/sessions", 2 * GIB),
                       "/v1/sessions", 2 * GIB, b"CNAV") == 408
    assert 0.9 < time.monotonic() - t0 < 10
    assert rss(hostile) - before < RSS_SLACK


def test_bytes_in_flight_are_capped_across_drones(hostile, enrolled):
    creds, path = enrolled.creds, "/v1/sessions"
    socks = []
    url = urlparse(hostile.url)
    for name in ("D1", "D2"):  # 2 GiB each: the global cap of 4 GiB is then held
        sock = socket.create_connection((url.hostname, url.port), timeout=30)
        head = head_for(creds[name], path, 2 * GIB)
        lines = [f"POST {path} HTTP/1.1", f"Host: {url.netloc}", f"Content-Length: {2 * GIB}",
                 *(f"{k}: {v}" for k, v in head.items()), "", ""]
        sock.sendall("\r\n".join(lines).encode() + b"CNAV")
        socks.append(sock)
    deadline = time.monotonic() + 5
    while NavClient(hostile.url).health()["bytes_in_flight"] < 4 * GIB:
        assert time.monotonic() < deadline, "the two stalled uploads were not admitted"
        time.sleep(0.02)
    assert raw_request(hostile, head_for(creds["D3"], path, GIB), path, GIB) == 429
    for sock in socks:
        assert int(sock.recv(4096).split()[1]) == 408  # the idle timeout frees them
        sock.close()
    assert NavClient(hostile.url).health()["status"] == "ok"


def test_a_disconnect_mid_upload_frees_the_body_and_logs_one_line(hostile, enrolled):
    before = rss(hostile)
    raw_request(hostile, head_for(enrolled.creds["D4"], "/v1/sessions", 64 * 2**20),
                "/v1/sessions", 64 * 2**20, b"\0" * (32 * 2**20), hang_up=True)
    deadline = time.monotonic() + 20
    log = hostile.log_path
    assert log is not None
    while time.monotonic() < deadline and "disconnected" not in log.read_text():
        time.sleep(0.1)
    text = log.read_text()
    assert text.count("client disconnected after") == 1 and "Traceback" not in text
    assert rss(hostile) - before < RSS_SLACK
    assert NavClient(hostile.url).health()["status"] == "ok"


def test_an_upload_refused_before_its_body_is_read_is_told_why(hostile, enrolled):
    client = NavClient(hostile.url, credentials=enrolled.creds["D3"])
    held = [DroneSession.open(client, "tiny") for _ in range(2)]  # the per-drone cap of 2
    with pytest.raises(ServeError) as exc:
        DroneSession.open(client, "tiny")  # streams megabytes the server never reads
    assert (exc.value.status, exc.value.code) == (429, "too_many_sessions")
    for s in held:
        s.close()


# -- through the TestClient -----------------------------------------------------------------
def test_unenrolled_forged_replayed_and_stale_heads_are_refused(server, enrolled):
    tc, client = server
    body = b"x" * 10
    path = "/v1/sessions"
    stranger = DroneCredentials("X9", auth.identity_keypair()[0],
                                client.credentials.server_public_key)
    assert error(signed_post(tc, stranger, path, body))[:2] == (403, "not_enrolled")
    impostor = DroneCredentials("D1", auth.identity_keypair()[0],
                                client.credentials.server_public_key)
    assert error(signed_post(tc, impostor, path, body))[:2] == (401, "bad_signature")
    head = sign_request(enrolled.creds["D1"], "POST", path, hashlib.sha256(body).hexdigest(),
                        len(body), time.time())
    assert tc.post(path, content=body, headers=head).status_code == 400  # admitted: junk body
    assert error(tc.post(path, content=body, headers=head))[:2] == (401, "replayed_request")
    stale = sign_request(enrolled.creds["D1"], "POST", path, hashlib.sha256(body).hexdigest(),
                         len(body), time.time() - 3600)
    assert error(tc.post(path, content=body, headers=stale))[:2] == (401, "stale_request")
    altered = sign_request(enrolled.creds["D1"], "POST", path,
                           hashlib.sha256(body).hexdigest(), len(body), time.time())
    status, code, _ = error(tc.post(path, content=b"y" * 10, headers=altered))
    assert (status, code) == (400, "body_mismatch")


def test_an_old_client_gets_a_clear_error(server, enrolled):
    tc, client = server
    status, code, message = error(tc.post("/v1/sessions", content=b"CNAV\x01"))
    assert (status, code) == (426, "wire_version") and "update the drone" in message
    s = DroneSession.open(client, "tiny")
    v1 = bytearray(keys_body(s, fresh_parts(s)))
    v1[4] = 1
    v1[-32:] = hashlib.sha256(v1[:-32]).digest()
    status, code, message = error(signed_post(tc, enrolled.creds["D1"], "/v1/sessions",
                                              bytes(v1)))
    assert (status, code) == (400, "bad_envelope")
    assert "version 1 is not supported" in message and "update the drone" in message


class Attacker:
    """An active attacker between a drone's NavClient and the server: it may rewrite each
    request (method, path, keyword arguments) and each response."""

    def __init__(self, tc, on_request=None, on_response=None) -> None:
        self.tc, self.on_request, self.on_response = tc, on_request, on_response

    def request(self, method: str, path: str, **kw) -> httpx.Response:
        if self.on_request and path == "/v1/sessions":
            kw = self.on_request(kw)
        resp = self.tc.request(method, path, **kw)
        if self.on_response and path == "/v1/sessions":
            resp = self.on_response(resp)
        return resp

    def close(self) -> None:
        pass


def test_an_active_attacker_at_session_creation_is_detected_by_both_sides(
        server, enrolled, check_actions):
    tc, client = server
    victim = DroneSession.open(client, "tiny")
    own_keys = keys_body(victim, fresh_parts(victim))
    d1 = enrolled.creds["D1"]

    def substitute_keys(kw: dict) -> dict:  # the attacker's keys under the drone's head
        return {**kw, "content": own_keys,
                "headers": {**kw["headers"], "Content-Length": str(len(own_keys))}}

    def resign_as_drone(kw: dict) -> dict:  # ... and a head re-signed with its own key
        forged = DroneCredentials("D1", auth.identity_keypair()[0],
                                  d1.server_public_key)
        head = sign_request(forged, "POST", "/v1/sessions",
                            hashlib.sha256(own_keys).hexdigest(), len(own_keys), time.time())
        return {**kw, "content": own_keys, "headers": {**kw["headers"], **head,
                                                       "Content-Length": str(len(own_keys))}}

    for tamper, (status, code) in ((substitute_keys, (400, "body_mismatch")),
                                   (resign_as_drone, (401, "bad_signature"))):
        with pytest.raises(ServeError) as exc:
            DroneSession.open(NavClient(http=Attacker(tc, on_request=tamper), credentials=d1),
                              "tiny")
        assert (exc.value.status, exc.value.code) == (status, code)

    def substitute_share(resp: httpx.Response) -> httpx.Response:
        data = resp.json()
        data["server_x25519"] = auth.keypair()[1].hex()
        return httpx.Response(resp.status_code, json=data, request=resp.request)

    with pytest.raises(IntegrityError, match="pinned server key"):
        DroneSession.open(NavClient(http=Attacker(tc, on_response=substitute_share),
                                    credentials=d1), "tiny")
    check_actions(victim, 1, 3)


def test_a_server_with_another_identity_is_refused_by_the_drone(make_server, enrolled, tmp_path):
    tc, client = make_server(identity_file=str(tmp_path / "impostor.json"))
    with pytest.raises(IntegrityError, match="pinned server key"):
        DroneSession.open(client, "tiny")


def test_per_drone_caps_on_sessions_key_bytes_and_rate(make_server, enrolled, check_actions):
    tc, client = make_server(max_sessions_per_drone=1)
    d2 = NavClient(http=tc, credentials=enrolled.creds["D2"])
    a = DroneSession.open(client, "tiny")
    with pytest.raises(ServeError) as exc:
        DroneSession.open(client, "tiny")
    assert exc.value.status == 429 and "drone 'D1'" in exc.value.message
    b = DroneSession.open(d2, "tiny")  # another drone is not held back
    check_actions(a, 1, 0)
    check_actions(b, 1, 1)
    tc, client = make_server(max_key_bytes_per_drone=2**20)
    with pytest.raises(ServeError) as exc:
        DroneSession.open(client, "tiny")
    assert (exc.value.status, exc.value.code) == (429, "key_memory_full")
    tc, client = make_server(drone_requests_per_second=0.01, drone_request_burst=3)
    codes = [error(signed_post(tc, enrolled.creds["D1"], "/v1/sessions", b"x"))[1]
             for _ in range(4)]
    assert codes == ["bad_envelope"] * 3 + ["rate_limited"]
    assert error(signed_post(tc, enrolled.creds["D2"], "/v1/sessions", b"x"))[1] == \
        "bad_envelope"


def test_junk_sent_with_a_valid_token_does_not_keep_a_session_alive(make_server):
    tc, client = make_server(session_idle_seconds=0.6)
    s = DroneSession.open(client, "tiny")
    deadline = time.monotonic() + 1.2
    while time.monotonic() < deadline:
        status = signed_post(tc, client.credentials, f"/v1/sessions/{s.session_id}/act",
                             b"junk", s.token).status_code
        assert status in (400, 410)
        time.sleep(0.1)
    with pytest.raises(ServeError) as exc:
        s.act(np.zeros(s.program.input_shape, np.uint8))
    assert (exc.value.status, exc.value.code) == (410, "session_expired")
