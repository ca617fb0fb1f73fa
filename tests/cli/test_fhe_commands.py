import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ciphernav.cli import fhe_commands as fc
from ciphernav.cli.main import app
from ciphernav.fhe import program as P
from ciphernav.pipeline.costs import MEASURED_HERE
from ciphernav.pipeline.export import ExportedModel
from ciphernav.pipeline.intervals import INTERVAL_FRAMES

runner = CliRunner()


@pytest.mark.parametrize("command", [["compile", "--out"], ["fhe-eval", "--json"]])
def test_a_ring_limit_that_is_not_a_power_of_two_is_refused_before_any_work(tmp_path, command):
    res = runner.invoke(app, [*command, str(tmp_path / "out"), "--model",
                              str(tmp_path / "missing.pt"), "--max-ring", "100000"])
    assert res.exit_code == 2
    message = " ".join(res.output.replace("│", " ").split())
    assert "--max-ring must be a power of two >= 1024, got 100000" in message
    assert not (tmp_path / "out").exists()


def _square_program() -> P.Program:
    return P.Program((1, 2, 2), [P.flatten("f"), P.poly("sq", [0, 0, 1], (-0.5, 0.5)),
                                 P.output()])


def _deep_relu_program() -> P.Program:
    """A comparator of 12 f_1 stages (24 levels): more than ring 2^14 holds, bootstrapped or not."""
    stages = [[0.0, 1.5, 0.0, -0.5]] * 12
    return P.Program((1, 2, 2), [P.flatten("f"), P.relu_compare("r", 1.0, stages, (-1.0, 1.0)),
                                 P.output()])


@pytest.mark.parametrize("command", [["costs"], ["fhe-eval", "--json", "out.json"]])
def test_a_chain_too_deep_for_the_ring_limit_is_a_clear_error_naming_a_larger_ring(
        tmp_path, monkeypatch, command):
    def export(model, config, head):
        return ExportedModel(_deep_relu_program(), None, [], {"kind": "tiny"})

    monkeypatch.setattr(fc, "export_model", export)
    monkeypatch.setattr("ciphernav.pipeline.evaluation.export_model", export)
    monkeypatch.setattr("ciphernav.pipeline.evaluation.held_out_pool",
                        lambda model, worlds, source: np.full((20, 1, 2, 2), 9, np.uint8))
    samples = ["--samples", "1"] if command[0] == "fhe-eval" else []
    res = runner.invoke(app, [*command, *samples, "--model", str(tmp_path / "m.pt"),
                              "--max-ring", "16384"])
    assert res.exit_code == 2, res.output
    message = " ".join(res.output.replace("│", " ").split())
    assert "too deep for ring 16384" in message and "--max-ring 32768" in message
    assert res.exception is None or isinstance(res.exception, SystemExit)


def test_check_intervals_writes_the_rates_of_every_activation(tmp_path, monkeypatch):
    pool = np.full((600, 1, 2, 2), 100, dtype=np.uint8)
    asked = {}

    def export(model, config, head):
        asked["config"] = config
        return ExportedModel(_square_program(), None, [], {"kind": "tiny"})

    monkeypatch.setattr(fc, "export_model", export)
    monkeypatch.setattr(fc, "held_out_pool", lambda model, worlds, source: pool)
    out = tmp_path / "intervals.json"
    res = runner.invoke(app, ["check-intervals", "--model", str(tmp_path / "m.pt"),
                              "--json", str(out), "--worlds", "3", "--tanh-margin", "1.4"])
    assert res.exit_code == 0, res.output
    got = json.loads(out.read_text())
    assert got["frames"] == INTERVAL_FRAMES and got["pool_frames"] == 600
    assert got["frames_outside"] == 0
    assert got["layers"] == {"sq": {"approximates": True, "outside": 0,
                                    "inputs": 4 * INTERVAL_FRAMES, "fraction": 0.0}}
    assert got["kind"] == "tiny" and got["worlds"] == 3 and got["tanh_margin"] == 1.4
    assert asked["config"].tanh_margin == 1.4
    assert "provenance" in got


def test_costs_lists_every_steps_operations_and_says_how_to_get_seconds(tmp_path, monkeypatch):
    rng = np.random.default_rng(0)
    program = P.Program((1, 2, 3), [P.flatten("f"),
                                    P.dense("d", rng.normal(0, 0.3, (2, 6)), np.zeros(2)),
                                    P.poly("sq", [0, 0, 1], (-2.0, 2.0)), P.output()])
    monkeypatch.setattr(fc, "export_model",
                        lambda model, config, head: ExportedModel(program, None, [], {}))
    out = tmp_path / "costs.json"
    res = runner.invoke(app, ["costs", "--model", str(tmp_path / "m.pt"), "--json", str(out),
                              "--units", str(tmp_path / "none.json"), "--threads", "2"])
    assert res.exit_code == 0, res.output
    got = json.loads(out.read_text())["cost_model"]
    assert [s["name"] for s in got["steps"]] == ["f", "d", "sq"]
    linear = got["steps"][1]["operations"]
    assert {o["operation"] for o in linear} >= {"mult_plain"}
    assert got["predicted_seconds"] is None and "bench/ops.py" in got["note"]
    assert "mult_plain" in res.output


def test_fhe_eval_can_time_its_unit_costs_in_the_same_run(insecure_ckks):
    rng = np.random.default_rng(0)
    program = P.Program((1, 2, 3), [P.flatten("f"),
                                    P.dense("d", rng.normal(0, 0.3, (2, 6)), np.zeros(2)),
                                    P.output()])
    steps = len(fc.compile_program(program, insecure_ckks).steps)
    figures = {"omp_threads": 1, "steps": [{"seconds": 0.01}] * steps}
    table = fc._measured_costs(program, insecure_ckks, figures, Path("/nonexistent.json"), True)
    assert table.note == "" and table.units == MEASURED_HERE
    assert table.total("predicted") > 0 and table.total("measured") == pytest.approx(0.01 * steps)
    timed = {(e["operation"], e["level"]) for e in figures["units"]["seconds"]}
    assert {(op, lv) for r in table.rows for (op, lv) in r.operations} <= timed
    assert len(figures["units"]["load_before"]) == 3
