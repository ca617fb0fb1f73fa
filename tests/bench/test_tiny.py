"""bench.tiny: the tiny Program compiles on the ring its caller names; bad rings are refused."""

import dataclasses
import json

import numpy as np
import pytest

from ciphernav.bench.tiny import ring_label, tiny_ckks, tiny_program
from ciphernav.fhe import compile as C
from ciphernav.fhe import plain


def test_the_tiny_program_compiles_on_the_ring_given_as_json(insecure_ckks):
    cfg = tiny_ckks(json.dumps(dataclasses.asdict(insecure_ckks)))
    assert cfg == insecure_ckks
    program = tiny_program(0)
    plan = C.compile(program, cfg)
    assert plan.params.ring_dim == insecure_ckks.ring_dim
    assert ring_label(cfg) == f"ring 2^12, {insecure_ckks.security_level}"
    assert plain.run(program, np.zeros((1, 4, 6))).output.shape == (2,)


@pytest.mark.parametrize("text", ["[1]", "not json", '{"no_such_field": 1}'])
def test_a_ring_that_is_no_ckks_config_is_refused_by_name(text):
    with pytest.raises(ValueError, match="--tiny wants a JSON object of CKKSConfig fields"):
        tiny_ckks(text)
