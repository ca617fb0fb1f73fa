"""`ciphernav train|evaluate --env airsim`: the world choice reaches the code that flies."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

pytest.importorskip("cosysairsim", reason="the AirSim client is not installed: "
                    "pip install -e '.[airsim]' to test the adapter against a fake simulator")

from fake_airsim import FakeAirSim  # noqa: E402
from typer.testing import CliRunner  # noqa: E402

import ciphernav.rl.policies  # noqa: E402
import ciphernav.rl.train  # noqa: E402
from ciphernav.cli.main import app  # noqa: E402
from ciphernav.config import AirSimConfig, PPOConfig  # noqa: E402
from ciphernav.rl.train import make_model  # noqa: E402
from ciphernav.sim.airsim import AirSimNavEnv, airsim_factory  # noqa: E402
from ciphernav.sim.evaluation import straight_policy  # noqa: E402

runner = CliRunner()


@pytest.fixture
def straight(monkeypatch):
    """Any --policy flies straight: the CLI's world plumbing is tested, not a network."""
    monkeypatch.setattr(ciphernav.rl.policies, "load_batch_policy", lambda path: straight_policy)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_evaluate_flies_its_episodes_in_airsim_and_writes_json(tmp_path, straight):
    out = tmp_path / "eval.json"
    with FakeAirSim(np.full((50, 50), 8.0, np.float32), obstacle=2.0) as sim:
        result = runner.invoke(app, ["evaluate", "--policy", "any.zip", "--episodes", "2",
                                     "--env", "airsim", "--airsim-port", str(sim.port),
                                     "--airsim-camera", "front_left", "--json", str(out)])
    assert result.exit_code == 0, result.output
    figures = json.loads(out.read_text())
    assert figures["world"] == "airsim" and figures["episodes"] == 2
    assert figures["collision_rate"] == 1.0  # the fake's wall 2 m ahead
    assert sim.methods().count("reset") == 2
    (requests, _), *_ = [p for m, p in sim.calls if m == "simGetImages"]
    assert requests[0]["camera_name"] == "front_left"


def test_evaluate_without_a_simulator_says_where_it_looked_and_how_to_fix_it(straight):
    port = _free_port()
    result = runner.invoke(app, ["evaluate", "--policy", "any.zip", "--env", "airsim",
                                 "--airsim-port", str(port)])
    assert result.exit_code == 1
    text = " ".join(result.output.split())
    assert f"127.0.0.1:{port}" in text and "--airsim-host/--airsim-port" in text


@pytest.fixture
def seen(monkeypatch):
    """What `ciphernav train` hands to the trainer (which does not run)."""
    seen = {}

    def fake_train(cfg, out, progress, world):
        seen.update(cfg=cfg, world=world)
        figures = {"success_rate": 0.0, "episodes": 1}
        return {"evaluation": figures, "straight_flight": figures, "wall_seconds": 0.0}

    monkeypatch.setattr(ciphernav.rl.train, "train", fake_train)
    return seen


def test_train_keeps_the_built_in_world_and_its_parallel_envs_by_default(tmp_path, seen):
    result = runner.invoke(app, ["train", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert seen["world"].name == "builtin" and seen["cfg"].n_envs == PPOConfig.n_envs
    result = runner.invoke(app, ["train", "--out", str(tmp_path), "--n-envs", "16"])
    assert result.exit_code == 0 and seen["cfg"].n_envs == 16


def test_train_passes_the_airsim_world_down_with_one_env(tmp_path, seen):
    result = runner.invoke(app, ["train", "--out", str(tmp_path), "--env", "airsim",
                                 "--airsim-host", "10.1.2.3", "--airsim-port", "4567",
                                 "--airsim-vehicle", "Drone1"])
    assert result.exit_code == 0, result.output
    assert seen["cfg"].n_envs == 1 and seen["world"].name == "airsim"
    airsim = seen["world"].make.keywords["airsim"]
    assert (airsim.host, airsim.port, airsim.vehicle) == ("10.1.2.3", 4567, "Drone1")


def test_train_refuses_parallel_envs_in_airsim(tmp_path):
    result = runner.invoke(app, ["train", "--out", str(tmp_path), "--env", "airsim",
                                 "--n-envs", "2"])
    assert result.exit_code == 2
    assert "at most 1" in result.output


def test_unknown_world_is_refused():
    result = runner.invoke(app, ["evaluate", "--policy", "x.zip", "--env", "unreal"])
    assert result.exit_code == 2
    assert "builtin, airsim" in result.output


def test_ppo_learns_from_rollouts_in_the_airsim_world_and_refuses_a_second_env():
    cfg = PPOConfig(timesteps=16, n_envs=1, n_steps=16, batch_size=16, n_epochs=1)
    with FakeAirSim(np.full((50, 50), 8.0, np.float32), obstacle=1.0) as sim:
        world = airsim_factory(AirSimConfig(port=sim.port))
        model = make_model(cfg, world=world)
        assert isinstance(model.env.envs[0].unwrapped, AirSimNavEnv)
        model.learn(total_timesteps=cfg.timesteps)
        model.env.close()
        with pytest.raises(ValueError, match="at most 1"):
            make_model(PPOConfig(n_envs=2), world=world)
    assert sim.methods().count("moveByVelocityBodyFrame") == 16
