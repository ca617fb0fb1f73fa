"""The fleet's key store and stored sessions in one process, without Ray
(`serve.server.keystore`, `serve.server.stored`): one replica at a time over a shared store,
as when one dies and the next takes over."""

from __future__ import annotations

import errno
import hashlib
import time
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from ciphernav.config import ServerConfig
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation
from ciphernav.serve.server import keystore
from ciphernav.serve.server.app import create_app
from ciphernav.serve.server.keystore import KeyStore, StoreKey
from ciphernav.serve.server.stored import StoredSessions
from ciphernav.serve.wire import auth
from ciphernav.serve.wire.errors import ServeError
from ciphernav.serve.wire.identity import sign_request


class Replicas:
    """Replicas over one key store, started one at a time (OpenFHE's key maps are global to
    a process, so two live replicas need two processes: `test_fleet`)."""

    def __init__(self, models_dir: Path, enrolled, root: Path, **caps) -> None:
        self.cfg = ServerConfig(allow_insecure_params=True, drones_file=str(enrolled.drones),
                                models_dir=str(models_dir), max_sessions_per_drone=8,
                                drone_requests_per_second=10_000, drone_request_burst=10_000,
                                **caps)
        self.enrolled = enrolled
        self.root = root
        self.key = StoreKey.load_or_create(root.parent / f"{root.name}.key")
        self.store = KeyStore(root, self.key, self.cfg.session_idle_seconds).prepare()
        self.live: TestClient | None = None
        self.count = 0

    def start(self) -> TestClient:
        self.stop()
        self.count += 1
        app = create_app(self.cfg, sessions=StoredSessions.factory(self.store,
                                                                   f"r{self.count}"))
        self.live = TestClient(app)
        self.live.__enter__()
        return self.live

    def nav(self, drone: str = "D1") -> NavClient:
        assert self.live is not None
        return NavClient(http=self.live, credentials=self.enrolled.creds[drone])

    def stop(self) -> None:
        if self.live is not None:
            self.live.__exit__(None, None, None)
            self.live = None


@pytest.fixture()
def replicas(models_dir, enrolled, tmp_path):
    made: list[Replicas] = []

    def make(**caps) -> Replicas:
        made.append(Replicas(models_dir, enrolled, tmp_path / "store", **caps))
        return made[-1]

    yield make
    for r in made:
        r.stop()


def rebind(session: DroneSession, nav: NavClient) -> DroneSession:
    """The same drone session, talking through another replica."""
    session.client = nav
    return session


def files_under(root: Path) -> list[Path]:
    return [p for p in root.rglob("*") if p.is_file()]


def test_store_secrets_are_unreadable_without_the_server_key(replicas):
    r = replicas()
    r.start()
    session = DroneSession.open(r.nav(), "tiny")
    digest = auth.token_digest(session.token)
    secrets = [session.mac_key, digest, session.token.encode()]
    for path in files_under(r.root):
        data = path.read_bytes()
        for s in secrets:
            assert s not in data and s.hex().encode() not in data, path
    with pytest.raises(ServeError) as err:
        KeyStore(r.root, StoreKey(bytes(32)), 600).read(session.session_id)
    assert err.value.status == 500 and err.value.code == "key_store_unreadable"
    record = r.store.read(session.session_id)
    assert record.mac_key == session.mac_key and record.token_digest == digest


def test_a_session_outlives_its_replica_and_its_numbers_stay_spent(replicas, check_actions):
    r = replicas()
    r.start()
    session = DroneSession.open(r.nav(), "tiny")
    check_actions(session, 3, seed=1)
    old = session.seal_observation(encode_observation(
        np.zeros(session.program.input_shape, np.uint8), session.program.input_shape))
    session.post_observation(old)
    r.start()  # the first replica is gone; the next takes the session up from the store
    rebind(session, r.nav())
    with pytest.raises(ServeError) as err:
        session.post_observation(old)
    assert err.value.status == 409 and err.value.code == "replayed"
    check_actions(session, 3, seed=2)
    health = r.nav().health()["fleet"]
    assert health["loaded_from_store"] == 1
    assert health["loads_per_session"][session.session_id] == 2 and health["double_loads"] == 1


def test_keys_missing_from_the_store_are_404_and_the_replica_keeps_serving(replicas, check_actions):
    r = replicas()
    r.start()
    session = DroneSession.open(r.nav(), "tiny")
    r.start()
    (r.root / "sessions" / session.session_id / "rotation_keys.key").unlink()
    rebind(session, r.nav())
    with pytest.raises(ServeError) as err:
        check_actions(session, 1, seed=3)
    assert err.value.status == 404 and err.value.code == "session_keys_missing"
    assert "rotation_keys.key" in err.value.message
    fresh = DroneSession.open(r.nav("D2"), "tiny")
    check_actions(fresh, 2, seed=4)


def test_a_deleted_session_is_gone_for_the_next_replica(replicas, check_actions):
    r = replicas()
    r.start()
    session = DroneSession.open(r.nav(), "tiny")
    session.close()
    r.start()
    rebind(session, r.nav())
    with pytest.raises(ServeError) as err:
        check_actions(session, 1, seed=5)
    assert err.value.status == 410 and err.value.code == "session_deleted"


def test_an_unwritable_store_is_503_and_keeps_nothing(replicas):
    r = replicas()
    r.start()
    r.store.tmp.rmdir()
    r.store.tmp.write_text("not a folder")  # root ignores permissions; a file blocks the path
    with pytest.raises(ServeError) as err:
        DroneSession.open(r.nav(), "tiny")
    assert err.value.status == 503 and err.value.code == "key_store_unwritable"
    assert "tmp" in err.value.message
    assert not any((r.root / "sessions").iterdir())
    assert r.nav().health()["sessions"] == 0


def test_a_full_store_is_507_and_keeps_nothing(replicas, monkeypatch, check_actions):
    r = replicas()
    r.start()
    real = keystore._write

    def fill_up(path: Path, data) -> None:
        if path.name == "rotation_keys.key":
            path.write_bytes(bytes(data)[:100])
            raise OSError(errno.ENOSPC, "No space left on device")
        real(path, data)

    monkeypatch.setattr(keystore, "_write", fill_up)
    with pytest.raises(ServeError) as err:
        DroneSession.open(r.nav(), "tiny")
    assert err.value.status == 507 and err.value.code == "key_store_full"
    assert files_under(r.root / "tmp") == [] and not any((r.root / "sessions").iterdir())
    monkeypatch.setattr(keystore, "_write", real)
    check_actions(DroneSession.open(r.nav(), "tiny"), 2, seed=6)  # its keys were dropped too


def test_the_session_cap_holds_across_replicas(replicas):
    r = replicas(max_sessions=2)
    r.start()
    DroneSession.open(r.nav("D1"), "tiny")
    DroneSession.open(r.nav("D2"), "tiny")
    r.start()  # holds none of them, yet counts them
    with pytest.raises(ServeError) as err:
        DroneSession.open(r.nav("D3"), "tiny")
    assert err.value.status == 429 and err.value.code == "too_many_sessions"
    assert r.nav().health()["sessions"] == 2


def test_an_idle_session_expires_fleet_wide(replicas, check_actions):
    r = replicas(session_idle_seconds=0.5)
    r.start()
    session = DroneSession.open(r.nav(), "tiny")
    r.start()
    r.store.wall = lambda: 1e12  # long after its last use
    rebind(session, r.nav())
    assert r.nav().health()["sessions"] == 0
    with pytest.raises(ServeError) as err:
        check_actions(session, 1, seed=7)
    assert err.value.status == 410 and err.value.code == "session_expired"


def test_a_signed_head_one_replica_saw_is_refused_by_the_next(replicas, enrolled):
    r = replicas()
    r.start()
    path = f"/v1/sessions/{'0' * 32}"
    head = sign_request(enrolled.creds["D1"], "DELETE", path,
                        hashlib.sha256(b"").hexdigest(), 0, time.time())
    assert r.live is not None
    assert r.live.delete(path, headers=head).status_code == 404  # admitted, no such session
    r.start()
    assert r.live is not None
    again = r.live.delete(path, headers=head)
    assert again.status_code == 401 and again.json()["error"]["code"] == "replayed_request"
