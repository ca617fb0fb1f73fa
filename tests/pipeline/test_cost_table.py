"""pipeline.costs: the cost table of a plan, with and without unit costs."""

import json

import numpy as np
import pytest

from ciphernav.fhe import program as prog
from ciphernav.fhe.compile import compile
from ciphernav.fhe.costs import UnitCosts, params_key, plan_costs
from ciphernav.pipeline.costs import MEASURED_HERE, cost_table, table_lines


def _plan(config):
    rng = np.random.default_rng(0)
    ops = [prog.flatten("f"), prog.dense("d1", rng.normal(0, 0.3, (4, 6)), np.zeros(4)),
           prog.poly("sq", [0.0, 0.5, 0.2], (-3.0, 3.0)),
           prog.dense("d2", rng.normal(0, 0.3, (2, 4)), np.zeros(2)), prog.output()]
    return compile(prog.Program((1, 2, 3), ops), config)


def test_the_table_predicts_from_unit_costs_beside_the_measured_seconds(tmp_path, insecure_ckks):
    plan = _plan(insecure_ckks)
    counts = plan_costs(plan).total()
    units = UnitCosts(params_key(plan.params), 2, {k: 0.01 for k in counts})
    path = tmp_path / "ops.json"
    path.write_text(json.dumps({"units": [units.to_dict()]}))
    measured = [0.1] * len(plan.steps)
    table = cost_table(plan, path, 2, measured)
    assert table.note == "" and table.total("measured") == pytest.approx(0.1 * len(plan.steps))
    steps = plan_costs(plan).steps
    assert table.total("predicted") == pytest.approx(0.01 * sum(sum(s.counts.values())
                                                                for s in steps))
    rows = table.to_dict()["steps"]
    assert [r["name"] for r in rows] == [s.name for s in steps]
    assert all(r["measured_seconds"] == 0.1 for r in rows)
    assert any("mult_plain" in line for line in table_lines(table))


def test_without_unit_costs_the_table_lists_operations_and_says_how_to_measure(tmp_path,
                                                                              insecure_ckks):
    table = cost_table(_plan(insecure_ckks), tmp_path / "none.json", 2)
    assert table.total("predicted") is None and "bench/ops.py" in table.note
    assert all(r.operations for r in table.rows if r.kind == "linear")
    assert all(r.bound_operations["mult_plain", lv] == n for r in table.rows
               for (op, lv), n in r.operations.items() if op == "mult_plain")


def test_a_measured_list_of_another_length_is_refused(tmp_path, insecure_ckks):
    with pytest.raises(ValueError, match="measured steps"):
        cost_table(_plan(insecure_ckks), tmp_path / "none.json", 2, [1.0])


def test_unit_costs_timed_in_the_run_predict_and_other_parameters_are_named(insecure_ckks):
    plan = _plan(insecure_ckks)
    units = UnitCosts(params_key(plan.params), 2, {k: 0.01 for k in plan_costs(plan).total()})
    table = cost_table(plan, units, 2)
    assert table.units == MEASURED_HERE and table.note == ""
    assert table.total("predicted") == pytest.approx(
        0.01 * sum(sum(s.counts.values()) for s in plan_costs(plan).steps))
    other = cost_table(plan, units, 1)
    assert other.total("predicted") is None and "at 2 threads" in other.note
