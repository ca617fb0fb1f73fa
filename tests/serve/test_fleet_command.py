"""`ciphernav serve --replicas N` end to end, in a child process with its own local Ray
instance (`serve.fleet`; the fleet's behaviour is tests/serve/test_fleet.py's)."""

from __future__ import annotations

from ciphernav.serve.drone.client import DroneSession, NavClient
from ciphernav.serve.server.process import ServerProcess


def test_serve_replicas_runs_a_fleet_until_stopped(enrolled, models_dir, tmp_path, check_actions):
    """A fleet of one replica: a drone's decisions, its session in the store, and a clean
    stop (Ray with it) on SIGTERM."""
    store = tmp_path / "store"
    srv = ServerProcess(models_dir, drones=enrolled.drones, threads=1,
                        log_path=tmp_path / "fleet.log",
                        extra_args=["--replicas", "1", "--key-store", str(store), "--store-key",
                                    str(tmp_path / "key"), "--allow-insecure-params"]).start()
    assert srv.proc is not None
    try:
        nav = NavClient(srv.url, credentials=enrolled.creds["D2"])
        assert nav.health()["fleet"]["sessions_held"] == 0
        session = DroneSession.open(nav, "tiny")
        check_actions(session, 2, seed=11)
        assert (store / "sessions" / session.session_id / "secrets.bin").is_file()
        srv.proc.terminate()
        assert srv.proc.wait(timeout=120) == 0  # Ray's shutdown is slow on a busy machine
    finally:
        srv.kill()
