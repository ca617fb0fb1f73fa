"""One encrypted decision on a PyFlyt camera frame: the drone encrypts what PyFlytNav-v0's
camera sees, the server evaluates a (1, 50, 150) Program on it (insecure test ring), the
drone decrypts the command and PyFlyt flies it."""

from __future__ import annotations

import numpy as np
import pytest
from fastapi.testclient import TestClient

pytest.importorskip("PyFlyt", reason="PyFlyt is not installed: `make setup` installs it")

from ciphernav.config import ServerConfig  # noqa: E402
from ciphernav.fhe import plain  # noqa: E402
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation  # noqa: E402
from ciphernav.serve.server.app import create_app  # noqa: E402
from ciphernav.sim.pyflyt_nav import PyFlytNavEnv  # noqa: E402


def test_a_pyflyt_frame_flies_one_encrypted_decision(frame_models_dir, enrolled):
    env = PyFlytNavEnv()
    app = create_app(ServerConfig(models_dir=str(frame_models_dir), allow_insecure_params=True,
                                  drones_file=str(enrolled.drones)))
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
