"""pipeline.export.check_plan: a plan length that does not fit the model's output or the
ciphertext is refused at compile time."""

import numpy as np
import pytest

from ciphernav.fhe import compile as C
from ciphernav.fhe import program as P
from ciphernav.pipeline.errors import PipelineError
from ciphernav.pipeline.export import check_plan


def _program(outputs: int) -> P.Program:
    rng = np.random.default_rng(0)
    return P.Program((1, 2, 3), [P.flatten("f"), P.dense("d", rng.normal(size=(outputs, 6)),
                                                         np.zeros(outputs)), P.output()])


def test_a_plan_that_matches_the_output_passes_and_says_what_it_leaves_free(insecure_ckks):
    program = _program(8)
    plan = C.compile(program, insecure_ckks)
    assert check_plan(program, plan, 4) == plan.params.slots - 8


def test_a_plan_length_other_than_the_models_output_is_refused(insecure_ckks):
    program = _program(8)
    with pytest.raises(PipelineError, match="answers 8 values, a plan of 5 commands is 10"):
        check_plan(program, C.compile(program, insecure_ckks), 5)


def test_a_plan_longer_than_the_ciphertext_is_refused(insecure_ckks):
    program = _program(8)
    plan = C.compile(program, insecure_ckks)
    with pytest.raises(PipelineError, match="slots"):
        check_plan(_program(2 * plan.params.slots + 2), plan, plan.params.slots + 1)
