"""fhe.costs: the cost model's operation counts equal an instrumented run's OpenFHE calls."""

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from ciphernav.fhe import backend
from ciphernav.fhe import program as prog
from ciphernav.fhe.compile import compile
from ciphernav.fhe.costs import (
    CostError,
    UnitCosts,
    load_unit_costs,
    lower_bound,
    params_key,
    plan_costs,
    predict,
)
from ciphernav.fhe.execute import encrypt_input, make_context, make_keys, run
from ciphernav.fhe.ops.linear import LinearStep

SHIPPED = Path(__file__).parents[2] / "src/ciphernav/assets/programs/student_fhe"


def _every_kind(rng: np.random.Generator) -> prog.Program:
    """conv, square, flatten, dense, a Chebyshev poly, an affine step, a comparator ReLU."""
    ops = [prog.conv2d("c", rng.normal(0, 0.3, (3, 1, 3, 3)), rng.normal(0, 0.1, 3), 1, 1),
           prog.poly("sq", [0.1, 0.5, 0.2], (-4.0, 4.0), replaces="square"),
           prog.flatten("flat"),
           prog.dense("d1", rng.normal(0, 0.1, (8, 72)), rng.normal(0, 0.1, 8)),
           prog.poly("p5", [0.0, 0.5, 0.0, -0.1, 0.0, 0.01], (-4.0, 4.0), replaces="tanh"),
           prog.relu_compare("r", 3.0, [[0.0, 1.5, 0.0, -0.5]]),
           prog.dense("d2", rng.normal(0, 0.3, (2, 8)), np.zeros(2)), prog.output()]
    return prog.Program((1, 4, 6), ops)


def _counted_run(plan) -> list[Counter]:
    """Each step's OpenFHE calls, counted, on one random frame; then the closing rescale's."""
    ctx = make_context(plan)
    keys = make_keys(ctx, plan)
    view, counter = backend.counting_context(ctx)
    counts = counter.counts
    x = np.random.default_rng(5).random(plan.program.input_shape)
    cts = encrypt_input(ctx, plan, keys.public, x)
    per_step = []

    def before_step(i, step):
        per_step.append(Counter(counts))

    run(view, plan, cts, before_step=before_step)
    marks = per_step + [Counter(counts)]
    backend.clear_eval_keys(ctx.cc)
    return [b - a for a, b in zip(marks[:-1], marks[1:])]


def _check(plan):
    model = plan_costs(plan)
    counted = _counted_run(plan)
    assert len(counted) == len(model.steps)
    for cost, real in zip(model.steps, counted):
        assert cost.counts == real, cost.name
    return model


def test_the_models_counts_equal_the_openfhe_calls_of_every_step_kind(insecure_ckks):
    plan = compile(_every_kind(np.random.default_rng(0)), insecure_ckks)
    model = _check(plan)
    kinds = {c.kind for c in model.steps}
    assert {"linear", "square", "poly", "relu", "affine"} <= kinds
    ops = {op for c in model.steps for op, _ in c.counts}
    assert {"hoisted_rotate", "rotate", "mult", "square", "mult_plain", "rescale"} <= ops


def test_the_models_counts_equal_the_openfhe_calls_of_the_shipped_student(insecure_ckks):
    program = prog.load(SHIPPED)
    program.ckks = None  # recompiled on the insecure ring (ring 2^14: the frame's size)
    model = _check(compile(program, insecure_ckks))
    ops = {op for c in model.steps for op, _ in c.counts}
    assert {"hoisted_rotate", "rotate", "mult_plain", "rescale"} <= ops
    assert {"extended_rotate", "extend", "mod_down"} & ops  # its lazy giant sums


def _units(plan, seconds=1e-3):
    counts = plan_costs(plan).total()
    return UnitCosts(params_key(plan.params), 2, {k: seconds for k in counts})


def test_predicted_seconds_are_counts_times_unit_costs_and_missing_units_are_named(
        insecure_ckks):
    plan = compile(_every_kind(np.random.default_rng(1)), insecure_ckks)
    units = _units(plan)
    costs = plan_costs(plan)
    got = predict(plan, units)
    assert got.seconds == pytest.approx(1e-3 * sum(sum(c.counts.values()) for c in costs.steps))
    assert 0 < got.bound_seconds < got.seconds
    partial = UnitCosts(units.params, 2, dict(list(units.seconds_of.items())[1:]))
    with pytest.raises(CostError, match="no unit cost"):
        partial.seconds(costs.total())


def test_the_lower_bound_keeps_every_diagonal_product_and_needs_fewer_rotations(insecure_ckks):
    plan = compile(_every_kind(np.random.default_rng(2)), insecure_ckks)
    costs = plan_costs(plan)
    bound = lower_bound(plan, costs)
    for step, c, b in zip(plan.steps, costs.steps, bound.steps):
        if isinstance(step, LinearStep):
            assert b.total("mult_plain") == c.total("mult_plain") == step.linear.map.num_diagonals
            switches = sum(c.total(op) for op in ("rotate", "hoisted_rotate", "extended_rotate"))
            assert b.total("hoisted_rotate") <= switches
        else:
            assert b.counts == c.counts


def test_unit_costs_load_by_parameters_and_threads(tmp_path, insecure_ckks):
    plan = compile(_every_kind(np.random.default_rng(3)), insecure_ckks)
    units = _units(plan)
    path = tmp_path / "ops.json"
    path.write_text(json.dumps({"units": [units.to_dict()]}))
    assert load_unit_costs(path, plan.params, 2) == units
    with pytest.raises(CostError, match="at 1 threads"):
        load_unit_costs(path, plan.params, 1)
    with pytest.raises(CostError, match="does not exist"):
        load_unit_costs(tmp_path / "none.json", plan.params, 2)
