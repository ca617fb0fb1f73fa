"""The AirSim world without its optional client: importable, registered, and a clear error."""

from __future__ import annotations

import subprocess
import sys

import gymnasium as gym
import pytest

from ciphernav.sim import AIRSIM_ENV_ID
from ciphernav.sim.airsim import AirSimError, AirSimNavEnv


def test_the_adapter_and_the_cli_import_without_the_client_and_its_transport():
    hide = "; ".join(f"sys.modules[{m!r}] = None" for m in ("cosysairsim", "msgpackrpc", "msgpack"))
    code = f"import sys; {hide}; import ciphernav.sim.airsim, ciphernav.cli.main"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr


def test_the_airsim_env_is_registered():
    assert gym.spec(AIRSIM_ENV_ID).entry_point == "ciphernav.sim.airsim:AirSimNavEnv"


def test_making_the_env_without_the_client_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "cosysairsim", None)
    with pytest.raises(AirSimError, match=r"pip install 'ciphernav\[airsim\]'"):
        AirSimNavEnv()
