"""`ciphernav latency-sweep`, and `--latency` refused where it is no duration."""

import json

import pytest
import torch
from typer.testing import CliRunner

from ciphernav.cli.main import app
from ciphernav.models.files import save_model
from ciphernav.models.student import student2

runner = CliRunner()


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("sweep") / "s.pt"
    save_model(path, student2(filters=4, features_dim=8, trunk_hidden=8), "student2")
    return path


def test_latency_sweep_writes_each_policy_at_each_latency_and_a_figure(policy, tmp_path):
    out = tmp_path / "sweep.json"
    res = runner.invoke(app, ["latency-sweep", "--policy", str(policy), "--latencies",
                              "0,0.5,2", "--episodes", "3", "--json", str(out)])
    assert res.exit_code == 0, res.output
    sweep = json.loads(out.read_text())
    points = {(p["policy"], p["latency_seconds"]): p for p in sweep["points"]}
    assert set(points) == {("straight flight", 0.0), ("s.pt", 0.0), ("s.pt", 0.5),
                           ("s.pt", 2.0)}
    # at 2 s a one-action policy decides about once per 20 steps
    slow, lockstep = points[("s.pt", 2.0)], points[("s.pt", 0.0)]
    assert slow["decisions"] <= 3 * (slow["mean_steps"] / 20 + 1)
    assert lockstep["decisions"] == 3 * lockstep["mean_steps"]
    assert out.with_suffix(".png").stat().st_size > 0
    assert sweep["provenance"]["command"] and sweep["world"] == "builtin"


def test_latency_sweep_flies_the_world_env_names(policy, tmp_path):
    pytest.importorskip("PyFlyt")
    out = tmp_path / "sweep.json"
    res = runner.invoke(app, ["latency-sweep", "--env", "pyflyt", "--policy", str(policy),
                              "--latencies", "0.5", "--episodes", "1", "--json", str(out)])
    assert res.exit_code == 0, res.output
    sweep = json.loads(out.read_text())
    assert sweep["world"] == "pyflyt"
    assert {p["policy"] for p in sweep["points"]} == {"straight flight", "s.pt"}


def test_latency_sweep_refuses_an_unknown_world(policy, tmp_path):
    res = runner.invoke(app, ["latency-sweep", "--env", "mars", "--policy", str(policy),
                              "--json", str(tmp_path / "s.json")])
    assert res.exit_code != 0 and "mars" in res.output
    assert not (tmp_path / "s.json").exists()


@pytest.mark.parametrize("value", ["-1", "soon"])
def test_evaluate_refuses_a_latency_that_is_no_duration(policy, value):
    res = runner.invoke(app, ["evaluate", "--policy", str(policy), "--episodes", "1",
                              "--latency", value])
    assert res.exit_code == 2
    assert "latency" in res.output


def test_evaluate_refuses_a_measured_latency_in_plaintext(policy):
    res = runner.invoke(app, ["evaluate", "--policy", str(policy), "--episodes", "1",
                              "--latency", "measured"])
    assert res.exit_code == 2 and "measures no latency" in " ".join(res.output.split())


def test_fly_refuses_a_negative_latency_before_connecting():
    res = runner.invoke(app, ["fly", "--server", "http://127.0.0.1:9", "--json", "x.json",
                              "--latency", "-0.5"])
    assert res.exit_code == 2 and "latency" in res.output


def test_collect_refuses_a_latency_without_a_plan(policy, tmp_path):
    res = runner.invoke(app, ["collect", "--policy", str(policy), "--steps", "4", "--out",
                              str(tmp_path / "d.npz"), "--latency", "1"])
    assert res.exit_code == 2 and "--plan" in res.output
