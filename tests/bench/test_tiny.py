"""bench.tiny: the tiny Program compiles on the ring its caller names; bad rings are refused."""

import dataclasses
import json

import numpy as np
import pytest

from ciphernav.bench.tiny import ring_label, tiny_ckks, tiny_program
from ciphernav.config import CKKSConfig
from ciphernav.fhe import compile as C
from ciphernav.fhe import plain


def test_the_tiny_program_compiles_on_the_ring_given_as_json(insecure_ckks):
    cfg = tiny_ckks(json.dumps(dataclasses.asdict(insecure_ckks)))
    assert cfg == insecure_ckks
    program = tiny_program(0)
    plan = C.compile(program, cfg)
    assert plan.params.ring_dim == insecure_ckks.ring_dim
    assert ring_label(cfg) == "ring 2^12, no security level (test ring)"
    assert plain.run(program, np.zeros((1, 4, 6))).output.shape == (2,)


def test_a_standard_ring_is_labelled_by_its_bits():
    assert ring_label(CKKSConfig(ring_dim=1 << 14)) == "ring 2^14, 128-bit"


@pytest.mark.parametrize("text", ["[1]", "not json", '{"no_such_field": 1}'])
def test_a_ring_that_is_no_ckks_config_is_refused_by_name(text):
    with pytest.raises(ValueError, match="--tiny wants a JSON object of CKKSConfig fields"):
        tiny_ckks(text)
