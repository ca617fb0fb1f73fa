"""The fleet (`serve.fleet`) on a local Ray instance started and stopped by a module fixture:
two replicas on the insecure test ring, concurrent drones, session affinity, a replayed
observation sent to the fleet, failover after a replica is killed, and a Ray address that
does not answer."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter

import httpx
import numpy as np
import pytest

from ciphernav.config import FleetConfig, ServerConfig
from ciphernav.serve import fleet
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation
from ciphernav.serve.server.process import free_port
from ciphernav.serve.wire.errors import ServeError

DRONES = ("D1", "D2", "D3", "D4")


class Seen:
    """An httpx client that notes which replica answered each request."""

    def __init__(self, url: str) -> None:
        self.replicas: list[str] = []
        self.http = httpx.Client(base_url=url, timeout=60, event_hooks={
            "response": [lambda r: self.replicas.append(r.headers.get(fleet.REPLICA_HEADER,
                                                                      "?"))]})


@pytest.fixture(scope="module")
def running(models_dir, enrolled, tmp_path_factory):
    folder = tmp_path_factory.mktemp("fleet")
    cfg = ServerConfig(allow_insecure_params=True, drones_file=str(enrolled.drones),
                       models_dir=str(models_dir), port=free_port(), max_sessions_per_drone=8,
                       drone_requests_per_second=10_000, drone_request_burst=10_000)
    fcfg = FleetConfig(replicas=2, threads=1, local_cpus=2, object_store_bytes=100 * 2**20,
                       key_store=str(folder / "store"), store_key_file=str(folder / "key"),
                       health_check_period_seconds=1.0)
    running = fleet.start(cfg, fcfg)
    try:
        yield running
    finally:
        running.stop()


def client(running, enrolled, drone: str = "D1") -> tuple[NavClient, Seen]:
    seen = Seen(running.url)
    return NavClient(http=seen.http, credentials=enrolled.creds[drone]), seen


def test_two_replicas_answer_behind_one_address(running, enrolled):
    nav, seen = client(running, enrolled)
    for _ in range(30):
        health = nav.health()
        assert health["wire_version"] == 2 and "fleet" in health
    assert len(set(seen.replicas)) == 2


def test_concurrent_drones_all_get_correct_actions(running, enrolled, check_actions):
    errors: list[BaseException] = []

    def drone(name: str, seed: int) -> None:
        try:
            nav, _ = client(running, enrolled, name)
            session = DroneSession.open(nav, "tiny")
            check_actions(session, 6, seed)
            session.close()
        except BaseException as exc:  # noqa: BLE001 (reported below)
            errors.append(exc)

    threads = [threading.Thread(target=drone, args=(n, i)) for i, n in enumerate(DRONES)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    assert not errors, errors


def test_a_session_stays_on_the_replica_holding_it(running, enrolled, check_actions):
    nav, seen = client(running, enrolled)
    session = DroneSession.open(nav, "tiny")
    time.sleep(1.0)  # the replica reports the session as loaded (every 0.1 s)
    first = len(seen.replicas)
    check_actions(session, 20, seed=3)
    counts = Counter(seen.replicas[first:])
    loads = fleet_loads(nav)
    session.close()
    # best effort routing, but the replica that reported the session takes nearly every
    # request, and no other one needed its keys
    assert counts.most_common(1)[0][1] >= 18, counts
    assert loads[session.session_id] == 1


def fleet_loads(nav: NavClient) -> dict[str, int]:
    """How many replicas loaded each live session (the store counts them)."""
    return nav.health()["fleet"]["loads_per_session"]


def test_a_replayed_observation_is_refused_by_any_replica(running, enrolled):
    nav, seen = client(running, enrolled)
    session = DroneSession.open(nav, "tiny")
    body = session.seal_observation(encode_observation(
        np.zeros(session.program.input_shape, np.uint8), session.program.input_shape))
    session.post_observation(body)
    for _ in range(6):  # whichever replica each one reaches
        with pytest.raises(ServeError) as err:
            session.post_observation(body)
        assert err.value.status == 409 and err.value.code == "replayed"
    session.close()


def test_unknown_session_is_404_and_the_fleet_keeps_serving(running, enrolled, check_actions):
    nav, _ = client(running, enrolled)
    session = DroneSession.open(nav, "tiny")
    ghost = "0" * 32
    with pytest.raises(ServeError) as err:
        nav.signed("POST", f"/v1/sessions/{ghost}/act", b"x",
                   headers={"Authorization": "Bearer t", "serve_multiplexed_model_id": ghost})
    assert err.value.status == 404 and err.value.code == "unknown_session"
    check_actions(session, 3, seed=5)
    session.close()


def test_a_killed_replica_hands_its_session_to_another(running, enrolled, check_actions):
    nav, seen = client(running, enrolled)
    session = DroneSession.open(nav, "tiny")
    check_actions(session, 3, seed=7)
    holder = seen.replicas[-1]
    os.kill(int(holder.rsplit("-", 1)[1]), signal.SIGKILL)
    t0 = time.perf_counter()
    check_actions(session, 1, seed=8)  # retried: the decision in flight only
    recovered = time.perf_counter() - t0
    check_actions(session, 5, seed=9)
    assert seen.replicas[-1] != holder
    assert recovered < 30
    loads = fleet_loads(nav)
    assert loads[session.session_id] >= 2
    session.close()


def test_an_unreachable_ray_address_stops_the_command_at_once(enrolled, models_dir):
    address = f"127.0.0.1:{free_port()}"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "ciphernav.cli.main", "serve", "--replicas",
                           "2", "--ray-address", address, "--drones", str(enrolled.drones),
                           "--models", str(models_dir), "--allow-insecure-params"],
                          capture_output=True, text=True, timeout=60,
                          env={**os.environ, "COLUMNS": "200"})
    assert proc.returncode == 2
    assert address in proc.stdout and "unreachable" in proc.stdout
    assert time.monotonic() - t0 < 20

