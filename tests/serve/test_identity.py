"""Enrolment files, Ed25519 signatures and signed request heads, without a server."""

from __future__ import annotations

import hashlib
import json

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey
from typer.testing import CliRunner

from ciphernav.cli.main import app
from ciphernav.serve.wire import auth, identity
from ciphernav.serve.wire.identity import (
    AllowList,
    DroneCredentials,
    IdentityError,
    ServerIdentity,
    enrol,
)


def test_ed25519_matches_rfc8032_test_1():
    private = bytes.fromhex("9d61b19deffd5a60ba844af492ec2cc44449c5697b326919703bac031cae7f60")
    public = bytes.fromhex("d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a")
    want = ("e5564300c360ac729086e2cc806e828a84877f1eb8e5d974d873e065224901555fb8821590a33bac"
            "c61e39701cf9b46bd25bf5f0595bbe24655141438e7a100b")
    assert auth.identity_public(private) == public
    # RFC 8032 signs the empty message; ours prefixes a label and a zero byte, so check the
    # primitive itself, then our own round trip
    assert Ed25519PrivateKey.from_private_bytes(private).sign(b"").hex() == want
    sig = auth.sign(private, b"label", b"data")
    assert auth.verify_signature(public, b"label", b"data", sig)
    assert not auth.verify_signature(public, b"other", b"data", sig)
    assert not auth.verify_signature(public, b"label", b"datA", sig)
    assert not auth.verify_signature(public, b"label", b"data", sig[:-1])


def test_enrol_writes_private_credentials_and_the_allow_list(tmp_path):
    drones = tmp_path / "server" / "drones.json"
    first = enrol("D1", drones, tmp_path / "drone1")
    second = enrol("D2", drones, tmp_path / "drone2")
    assert first.credentials_path.stat().st_mode & 0o777 == 0o600
    creds = DroneCredentials.load(first.credentials_path)
    assert creds.name == "D1" and creds.public_key == first.drone_public_key
    assert creds.server_public_key == second.server_public_key  # one server identity
    server = ServerIdentity.load_or_create(identity.default_server_identity(drones))
    assert server.public_key == creds.server_public_key
    assert AllowList.load(drones).drones == {"D1": first.drone_public_key,
                                             "D2": second.drone_public_key}
    first.credentials_path.chmod(0o644)
    with pytest.raises(IdentityError, match="chmod 600"):
        DroneCredentials.load(first.credentials_path)
    with pytest.raises(IdentityError, match="drone name"):
        enrol("../evil", drones, tmp_path)
    drones.write_text(json.dumps({"drones": {}}))
    with pytest.raises(IdentityError, match="allow-list"):
        AllowList.load(drones)


def test_enroll_command_prints_the_key_to_pin(tmp_path):
    drones, out = tmp_path / "drones.json", tmp_path / "out"
    result = CliRunner().invoke(app, ["enroll", "--name", "D7", "--drones", str(drones),
                                      "--out", str(out)])
    assert result.exit_code == 0, result.output
    creds = DroneCredentials.load(out / "D7.drone.json")
    assert creds.server_public_key.hex() in result.output.replace("\n", "")
    assert "D7" in AllowList.load(drones).drones


def test_a_signed_head_covers_method_path_length_and_body_hash(tmp_path):
    creds = DroneCredentials.load(enrol("D1", tmp_path / "d.json", tmp_path).credentials_path)
    digest = hashlib.sha256(b"body").hexdigest()
    head = identity.sign_request(creds, "POST", "/v1/sessions", digest, 4, 1000.0)
    assert head[identity.WIRE_HEADER] == "2" and head[identity.DRONE_HEADER] == "D1"
    assert identity.verify_request(creds.public_key, "POST", "/v1/sessions", 4, head)
    assert not identity.verify_request(creds.public_key, "POST", "/v1/sessions", 5, head)
    assert not identity.verify_request(creds.public_key, "DELETE", "/v1/sessions", 4, head)
    assert not identity.verify_request(creds.public_key, "POST", "/v1/other", 4, head)
    other = {**head, identity.BODY_HEADER: hashlib.sha256(b"x").hexdigest()}
    assert not identity.verify_request(creds.public_key, "POST", "/v1/sessions", 4, other)
    stranger = auth.identity_keypair()[1]
    assert not identity.verify_request(stranger, "POST", "/v1/sessions", 4, head)
