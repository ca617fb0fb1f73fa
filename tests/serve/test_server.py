"""The server through FastAPI's TestClient: correct actions, and every refusal as a clear 4xx."""

from __future__ import annotations

import hashlib
import json
import time

import numpy as np
import pytest

from ciphernav.fhe import backend, execute, plain
from ciphernav.serve.drone.client import DroneSession, IntegrityError, encode_observation
from ciphernav.serve.drone.flight import decide
from ciphernav.serve.server.sessions import UPLOAD_PARTS
from ciphernav.serve.wire.envelope import Kind, open_, seal
from ciphernav.serve.wire.errors import ServeError
from ciphernav.serve.wire.identity import DroneCredentials, sign_request

RNG = np.random.default_rng(5)


def obs_for(session: DroneSession) -> np.ndarray:
    return RNG.integers(0, 256, session.program.input_shape).astype(np.uint8)


def assert_correct(session: DroneSession, steps: int = 2) -> None:
    for _ in range(steps):
        obs = obs_for(session)
        got = session.act(obs).action
        want = plain.run(session.program, encode_observation(obs, obs.shape)).output
        np.testing.assert_allclose(got, want, atol=1e-4)


def error_of(resp) -> tuple[int, str, str]:
    err = resp.json()["error"]
    return resp.status_code, err["code"], err["message"]


def signed(tc, creds: DroneCredentials, method: str, path: str, body: bytes = b"",
           token: str | None = None):
    """A request under `creds`' signed head (and a bearer token if given)."""
    head = sign_request(creds, method, path, hashlib.sha256(body).hexdigest(), len(body),
                        time.time())
    auth = {"Authorization": f"Bearer {token}"} if token else {}
    return tc.request(method, path, content=body, headers={**head, **auth})


def act_raw(tc, session: DroneSession, body: bytes, token: str | None = None):
    return signed(tc, session.client.credentials, "POST",
                  f"/v1/sessions/{session.session_id}/act", body, token or session.token)


def upload_raw(tc, client, body: bytes):
    return signed(tc, client.credentials, "POST", "/v1/sessions", body)


def upload_parts(session: DroneSession) -> list[bytes]:
    """A fresh upload of `session`'s own model, as its parts (header first)."""
    keys = session.keys
    header = json.dumps({"model": session.description["name"],
                         "digest": session.description["digest"],
                         "x25519": "11" * 32}).encode()
    return [header, backend.context_to_bytes(session.ctx), backend.public_key_to_bytes(keys),
            backend.eval_mult_keys_to_bytes(keys), backend.rotation_keys_to_bytes(keys)]


def test_health_and_models_describe_what_a_drone_needs(server):
    tc, client = server
    health = client.health()
    assert {k: health[k] for k in ("status", "models", "sessions", "wire_version")} == \
        {"status": "ok", "models": 2, "sessions": 0, "wire_version": 2}
    assert health["server_public_key"] == client.credentials.server_public_key.hex()
    tiny = client.describe("tiny")
    assert tiny["input_shape"] == [1, 4, 6]
    assert tiny["input_layout"]["ciphertexts"] == 1
    assert tiny["ckks"]["ring_dim"] == 4096
    assert tiny["eval_keys"]["relinearization"] is True
    assert tiny["eval_keys"]["rotations"]
    assert tiny["output_shape"] == [2]


def test_encrypted_actions_match_plaintext_and_delete_clears_keys(server):
    tc, client = server
    s = DroneSession.open(client, "tiny")
    assert client.health()["sessions"] == 1
    assert_correct(s, 3)
    store = tc.app.state.store
    assert len(store._keys) == 1
    s.close()
    assert len(store._keys) == 0 and client.health()["sessions"] == 0
    status, code, _ = error_of(act_raw(tc, s, s.seal_observation(
        encode_observation(obs_for(s), s.program.input_shape))))
    assert (status, code) == (404, "unknown_session")


def test_unknown_model_session_and_token(server):
    tc, client = server
    with pytest.raises(ServeError) as exc:
        DroneSession.open(client, "nope")
    assert exc.value.status == 404 and "nope" in exc.value.message
    assert error_of(tc.get("/v1/models/nope/program"))[:2] == (404, "unknown_model")
    creds = client.credentials
    assert error_of(signed(tc, creds, "POST", "/v1/sessions/deadbeef/act", b"x", "t"))[:2] \
        == (404, "unknown_session")
    s = DroneSession.open(client, "tiny")
    body = s.seal_observation(encode_observation(obs_for(s), s.program.input_shape))
    assert error_of(act_raw(tc, s, body, token="wrong"))[:2] == (401, "bad_token")
    assert error_of(signed(tc, creds, "POST", f"/v1/sessions/{s.session_id}/act", body))[:2] \
        == (401, "bad_token")
    assert error_of(signed(tc, creds, "DELETE", f"/v1/sessions/{s.session_id}"))[:2] == \
        (401, "bad_token")
    assert_correct(s)


def test_bad_act_bodies_are_refused_and_the_server_keeps_serving(make_server):
    tc, client = make_server(max_act_body_bytes=2 * 2**20)
    a, b = DroneSession.open(client, "tiny"), DroneSession.open(client, "tiny")
    good = a.seal_observation(encode_observation(obs_for(a), a.program.input_shape))
    cases = {
        "truncated": good[: len(good) // 2],
        "corrupted": good[:100] + bytes([good[100] ^ 0xFF]) + good[101:],
        "random": RNG.integers(0, 256, 5000).astype(np.uint8).tobytes(),
        "empty": b"",
    }
    for name, body in cases.items():
        status, code, message = error_of(act_raw(tc, a, body))
        assert status == 400 and code == "bad_envelope", (name, message)
    status, code, message = error_of(act_raw(tc, a, b"\0" * (2 * 2**20 + 1)))
    assert (status, code) == (413, "body_too_large") and "limit" in message
    assert_correct(a)
    assert_correct(b)


def test_wrong_count_foreign_ciphertext_and_replay(server):
    tc, client = server
    a, b = DroneSession.open(client, "tiny"), DroneSession.open(client, "tiny")
    x = encode_observation(obs_for(a), a.program.input_shape)
    ct = backend.ciphertext_to_bytes(execute.encrypt_input(a.ctx, a.plan, a.keys.public, x)[0])
    a.seq += 1
    two = seal(Kind.OBSERVATION, [ct, ct], seq=a.seq, key=a.mac_key, session_id=a.session_id)
    status, code, message = error_of(act_raw(tc, a, two))
    assert (status, code) == (422, "wrong_ciphertext_count") and "takes 1" in message
    # b's ciphertext, correctly authenticated for a's session: refused by key tag
    foreign = b.seal_observation(x)
    parts = open_(foreign, Kind.OBSERVATION, key=b.mac_key, session_id=b.session_id).parts
    a.seq += 1
    smuggled = seal(Kind.OBSERVATION, parts, seq=a.seq, key=a.mac_key, session_id=a.session_id)
    status, code, message = error_of(act_raw(tc, a, smuggled))
    assert (status, code) == (422, "bad_ciphertext") and "another key" in message
    # b's message sent to a's session: its MAC is under b's key
    status, code, _ = error_of(act_raw(tc, a, foreign))
    assert (status, code) == (400, "bad_envelope")
    # replay of an accepted observation
    body = a.seal_observation(x)
    assert act_raw(tc, a, body).status_code == 200
    assert error_of(act_raw(tc, a, body))[:2] == (409, "replayed")
    assert_correct(a)
    assert_correct(b)


def test_bad_key_uploads(make_server):
    tc, client = make_server(max_key_upload_bytes=64 * 2**20)
    s = DroneSession.open(client, "tiny")
    parts = upload_parts(s)

    def post(ps: list[bytes] | bytes):
        body = ps if isinstance(ps, bytes) else seal(Kind.KEYS, ps)
        return error_of(upload_raw(tc, client, body))

    assert post(b"\0" * 100)[:2] == (400, "bad_envelope")
    assert post(parts[:3])[:2] == (400, "bad_upload")
    assert post(seal(Kind.KEYS, parts)[:-5])[:2] == (400, "bad_envelope")
    assert post(b"\0" * (64 * 2**20 + 1))[:2] == (413, "body_too_large")
    assert post([b"not json", *parts[1:]])[:2] == (400, "bad_header")
    wrong_ctx = bytearray(parts[1])
    wrong_ctx[-1] ^= 1
    assert post([parts[0], bytes(wrong_ctx), *parts[2:]])[:2] == (422, "context_mismatch")
    stale = json.dumps({**json.loads(parts[0]), "digest": "0" * 64}).encode()
    assert post([stale, *parts[1:]])[:2] == (409, "model_mismatch")
    # s's own keys again: their tag is already a live session's
    assert post(parts)[:2] == (409, "bad_eval_keys")
    # keys that are not a live session's, but whose tags do not match the public key
    ctx = s.ctx
    x, y = ctx.keygen(), ctx.keygen()
    ctx.rotation_keygen(y, s.plan.rotations)
    foreign = [backend.public_key_to_bytes(x), backend.eval_mult_keys_to_bytes(y),
               backend.rotation_keys_to_bytes(y)]
    status, code, message = post([parts[0], parts[1], *foreign])
    assert (status, code) == (400, "bad_eval_keys") and "public key" in message
    # a fresh key pair that lacks a rotation the model needs
    z = ctx.keygen()
    ctx.rotation_keygen(z, s.plan.rotations[:-1])
    short = [backend.public_key_to_bytes(z), backend.eval_mult_keys_to_bytes(z),
             backend.rotation_keys_to_bytes(z)]
    status, code, message = post([parts[0], parts[1], *short])
    assert (status, code) == (400, "bad_eval_keys") and "rotation_keys" in message
    # a checksum-valid public key whose header was changed (sizes that would make OpenFHE
    # allocate gigabytes): refused by its byte shape before OpenFHE parses it
    raw = bytearray(backend.ofhe.Serialize(s.keys.public, backend.ofhe.BINARY))
    raw[60] ^= 0x40
    crafted = backend.wrap_payload("public_key", bytes(raw))
    status, code, message = post([parts[0], parts[1], crafted, *parts[3:]])
    assert (status, code) == (400, "bad_public_key") and "structure differs" in message
    other = DroneSession.open(client, "flight8")
    assert_correct(s)
    assert_correct(other)
    assert tc.app.state.store.live() == 2


def test_a_serialised_secret_key_is_refused_everywhere(server):
    tc, client = server
    s = DroneSession.open(client, "tiny")
    secret = backend.ofhe.Serialize(s.keys.secret, backend.ofhe.BINARY)
    parts = upload_parts(s)
    assert upload_raw(tc, client, secret).status_code == 400
    pk_is_secret = backend.wrap_payload("public_key", secret)
    status, code, _ = error_of(upload_raw(tc, client, seal(
        Kind.KEYS, [parts[0], parts[1], pk_is_secret, *parts[3:]])))
    assert (status, code) == (400, "bad_public_key")
    header = json.dumps({**json.loads(parts[0]), "secret_key": secret.hex()[:64]}).encode()
    status, code, message = error_of(upload_raw(tc, client, seal(
        Kind.KEYS, [header, *parts[1:]])))
    assert (status, code) == (400, "bad_header") and "no field for a secret key" in message
    s.seq += 1
    as_ct = seal(Kind.OBSERVATION, [backend.wrap_payload("ciphertext", secret)], seq=s.seq,
                 key=s.mac_key, session_id=s.session_id)
    assert error_of(act_raw(tc, s, as_ct))[:2] == (400, "bad_ciphertext")
    assert len(UPLOAD_PARTS) == 5 and "secret" not in " ".join(UPLOAD_PARTS)
    assert_correct(s)


def test_session_caps(make_server):
    tc, client = make_server(max_sessions=2)
    a, b = DroneSession.open(client, "tiny"), DroneSession.open(client, "tiny")
    with pytest.raises(ServeError) as exc:
        DroneSession.open(client, "tiny")
    assert exc.value.status == 429 and exc.value.code == "too_many_sessions"
    a.close()
    c = DroneSession.open(client, "tiny")
    assert_correct(b)
    assert_correct(c)
    tc2, client2 = make_server(max_total_key_bytes=2**20)
    with pytest.raises(ServeError) as exc:
        DroneSession.open(client2, "tiny")
    assert exc.value.status == 429 and exc.value.code == "key_memory_full"


def test_idle_sessions_expire_with_410_and_lose_their_keys(make_server):
    tc, client = make_server(session_idle_seconds=0.3)
    s = DroneSession.open(client, "tiny")
    time.sleep(0.8)
    body = s.seal_observation(encode_observation(obs_for(s), s.program.input_shape))
    status, code, message = error_of(act_raw(tc, s, body))
    assert (status, code) == (410, "session_expired") and "expired" in message
    assert len(tc.app.state.store._keys) == 0
    fresh = DroneSession.open(client, "tiny")
    assert_correct(fresh, 1)


def test_a_tampered_action_is_rejected_and_brings_the_drone_no_command(server):
    tc, client = server
    s = DroneSession.open(client, "tiny")
    real_post = s.post_observation

    def tampering(body: bytes) -> bytes:
        reply = bytearray(real_post(body))
        reply[len(reply) // 2] ^= 0x01
        return bytes(reply)

    s.post_observation = tampering
    with pytest.raises(IntegrityError, match="authentication failed"):
        s.act(obs_for(s))
    rec = decide(s, obs_for(s), 0, 0)
    assert rec.action == [] and "IntegrityError" in rec.fault   # the drone flies on what it has
    s.post_observation = real_post
    assert_correct(s)


def test_secret_key_file_is_private_and_upload_reports_progress(server, tmp_path):
    tc, client = server
    seen: list[tuple[int, int]] = []
    path = tmp_path / "drone" / "secret.key"
    s = DroneSession.open(client, "tiny", secret_key_path=path,
                          progress=lambda done, total: seen.append((done, total)))
    assert path.stat().st_mode & 0o777 == 0o600
    assert seen and seen[-1] == (s.upload.upload_bytes, s.upload.upload_bytes)
    assert all(a <= b for (a, _), (b, _) in zip(seen, seen[1:]))
    assert backend.load_secret_key(path) is not None
    assert_correct(s, 1)


def test_models_encode_their_weights_at_start_up_within_the_cache_budget(make_server):
    tc, _ = make_server()
    full = {n: m.context.plaintext_cache_bytes() for n, m in tc.app.state.store.models.items()}
    assert all(b > 0 for b in full.values()), full
    budget = min(full.values()) // 2
    tc, nav = make_server(plaintext_cache_bytes=budget)
    for model in tc.app.state.store.models.values():
        assert 0 < model.context.plaintext_cache_bytes() <= budget
    session = DroneSession.open(nav, "tiny")
    assert_correct(session)
    for model in tc.app.state.store.models.values():
        assert model.context.plaintext_cache_bytes() <= budget
