"""One encrypted decision on a PyFlyt camera frame: the drone encrypts what PyFlytNav-v0's
camera sees, the server evaluates a (1, 50, 150) Program on it (insecure test ring), the
drone decrypts the command and PyFlyt flies it; and a short encrypted flight there."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

pytest.importorskip("PyFlyt", reason="PyFlyt is not installed: `make setup` installs it")

from ciphernav.config import ServerConfig, SimConfig  # noqa: E402
from ciphernav.fhe import plain  # noqa: E402
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation  # noqa: E402
from ciphernav.serve.drone.flight import fly  # noqa: E402
from ciphernav.serve.server.app import create_app  # noqa: E402
from ciphernav.sim.latency import Latency  # noqa: E402
from ciphernav.sim.pyflyt_nav import PyFlytNavEnv, pyflyt_factory  # noqa: E402


def _app(models_dir, enrolled):
    """An in-process server of the test ring that serves the enrolled drones."""
    return create_app(ServerConfig(models_dir=str(models_dir), allow_insecure_params=True,
                                   drones_file=str(enrolled.drones)))


def test_a_pyflyt_frame_flies_one_encrypted_decision(frame_models_dir, enrolled):
    env = PyFlytNavEnv()
    app = _app(frame_models_dir, enrolled)
    try:
        with TestClient(app) as http:
            session = DroneSession.open(NavClient(http=http, credentials=enrolled.creds["D1"]),
                                        "frame")
            obs, _ = env.reset(seed=0)
            decision = session.act(obs)
            want = plain.run(session.program, encode_observation(obs, obs.shape)).output
            np.testing.assert_allclose(decision.action.reshape(-1), np.ravel(want), atol=1e-3)
            command = np.clip(decision.action.reshape(-1)[:2], -1.0, 1.0).astype(np.float32)
            after, _, _, _, info = env.step(command)
            assert after.shape == (1, 50, 150) and info["distance"] > 0.0
            assert decision.bytes_up > 0 and decision.bytes_down > 0
    finally:
        env.close()


def test_an_encrypted_flight_in_pyflyt_records_its_world_and_a_gif(frame_models_dir, enrolled,
                                                                   tmp_path):
    app = _app(frame_models_dir, enrolled)
    gif = tmp_path / "pyflyt.gif"
    with TestClient(app) as http:
        session = DroneSession.open(NavClient(http=http, credentials=enrolled.creds["D1"]),
                                    "frame")
        result = fly(session, 1, seed=0, sim=SimConfig(max_steps=3), gif=gif,
                     latency=Latency(0.0), world=pyflyt_factory())
        session.close()
    episode = result["per_episode"][0]
    assert result["world"] == "pyflyt" and result["faults"] == 0
    assert episode["steps"] == episode["decisions"] <= 3  # lockstep: one decision a step
    assert result["max_action_diff"] < 1e-3
    # the same Program in plaintext flew the same PyFlyt world: a 3-step truncation both times
    assert episode["plaintext_steps"] == episode["steps"]
    assert gif.stat().st_size > 0
