"""Tiny Programs for the service tests, compiled through the shared `insecure_ckks` fixture.

`tiny` takes a (1, 4, 6) frame (ring 2^12: milliseconds per decision); `flight8` takes the
(1, 8, 24) stacked frames of an 8-pixel camera, so whole flights stay fast. Both are a dense
layer and a low-degree polynomial; `flight8` steers hard left so episodes end quickly.
`enrolled` enrols drones D1 to D4 (one allow-list, one server identity) for every server.
`check_actions` asks a session for actions on random frames and compares each with the
plaintext run of the session's own Program.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient

from ciphernav.config import ServerConfig, SimConfig
from ciphernav.fhe import compile as fcompile
from ciphernav.fhe import plain
from ciphernav.fhe import program as P
from ciphernav.serve.drone.client import DroneSession, NavClient, encode_observation
from ciphernav.serve.server.app import create_app
from ciphernav.serve.wire.identity import DroneCredentials, enrol

DRONES = ("D1", "D2", "D3", "D4")
#: test servers let a drone send this many requests per second (flights take milliseconds)
FAST = 10_000


def _check_actions(session: DroneSession, steps: int, seed: int) -> None:
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs = rng.integers(0, 256, session.program.input_shape).astype(np.uint8)
        want = plain.run(session.program, encode_observation(obs, obs.shape)).output
        np.testing.assert_allclose(session.act(obs).action, want, atol=1e-4)


@pytest.fixture
def check_actions() -> Callable[[DroneSession, int, int], None]:
    """`check_actions(session, steps, seed)`: encrypted actions equal the plaintext Program's."""
    return _check_actions


@dataclass(frozen=True)
class Enrolled:
    """An allow-list with drones D1 to D4, their credentials, and the server identity."""

    drones: Path
    identity: Path
    creds: dict[str, DroneCredentials]
    paths: dict[str, Path]


@pytest.fixture(scope="session")
def enrolled(tmp_path_factory) -> Enrolled:
    folder = tmp_path_factory.mktemp("enrolment")
    drones = folder / "drones.json"
    paths = {name: enrol(name, drones, folder / name).credentials_path for name in DRONES}
    return Enrolled(drones, folder / "server_identity.json",
                    {n: DroneCredentials.load(p) for n, p in paths.items()}, paths)


@pytest.fixture(scope="session")
def flight_sim() -> SimConfig:
    """An 8-pixel camera and short episodes, for the `flight8` model."""
    return SimConfig(frame_size=8, max_steps=25)


def _program(shape: tuple[int, ...], seed: int, bias: tuple[float, float]) -> P.Program:
    rng = np.random.default_rng(seed)
    n = int(np.prod(shape))
    return P.Program(shape, [
        P.flatten("flat"),
        P.dense("fc1", rng.normal(0, 1 / np.sqrt(n), (4, n)), rng.normal(0, 0.1, 4)),
        P.poly("act", [0.0, 1.0, 0.0, -0.2], (-2.0, 2.0), replaces="tanh"),
        P.dense("fc2", rng.normal(0, 0.3, (2, 4)), np.asarray(bias)),
        P.output(),
    ])


def build_models(folder: Path, ckks, names: dict[str, P.Program]) -> Path:
    """Compile each Program with the test ring and save it as a Program folder."""
    for name, program in names.items():
        fcompile.compile(program, ckks)
        P.save(program, folder / name)
    return folder


@pytest.fixture(scope="session")
def models_dir(tmp_path_factory, insecure_ckks) -> Path:
    return build_models(tmp_path_factory.mktemp("models"), insecure_ckks, {
        "tiny": _program((1, 4, 6), 0, (0.1, -0.1)),
        "flight8": _program((1, 8, 24), 1, (0.9, 0.0)),
    })


@pytest.fixture(scope="session")
def frame_models_dir(tmp_path_factory, insecure_ckks) -> Path:
    """A Program on the real (1, 50, 150) camera stack."""
    return build_models(tmp_path_factory.mktemp("frame_models"), insecure_ckks,
                        {"frame": _program((1, 50, 150), 2, (0.9, 0.0))})


def server_config(enrolment: Enrolled, **kw) -> ServerConfig:
    opts = {"drone_requests_per_second": FAST, "drone_request_burst": FAST,
            "max_sessions_per_drone": 8, **kw}
    return ServerConfig(allow_insecure_params=True, drones_file=str(enrolment.drones), **opts)


@pytest.fixture()
def make_server(models_dir, enrolled):
    """A factory of in-process servers (FastAPI TestClient) with chosen caps; the client it
    returns is drone D1's."""
    clients: list[TestClient] = []

    def make(**kw) -> tuple[TestClient, NavClient]:
        app = create_app(server_config(enrolled, models_dir=str(models_dir), **kw))
        tc = TestClient(app)
        tc.__enter__()
        clients.append(tc)
        return tc, NavClient(http=tc, credentials=enrolled.creds["D1"])

    yield make
    for tc in clients:
        tc.__exit__(None, None, None)


@pytest.fixture()
def server(make_server):
    return make_server()
