"""Helpers for the CKKS runtime tests.

OpenFHE's OpenMP threads slow down by an order of magnitude when the cores are shared with
other jobs, so the fhe tests run single-threaded unless the caller says otherwise.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402


def simulate_linear(plan, vecs):
    """Evaluate a kernels.linear.LinearPlan on plain slot vectors, rotation by rotation."""
    outs = []
    for o, terms in enumerate(plan.terms):
        acc = np.zeros(plan.map.slots)
        for g, lst in terms.items():
            inner = np.zeros(plan.map.slots)
            for i, b, v in lst:
                inner += v * np.roll(vecs[i], -b)
            acc += np.roll(inner, -g)
        for r in plan.map.fold:
            acc = acc + np.roll(acc, -r)
        if plan.map.bias[o] is not None:
            acc = acc + plan.map.bias[o]
        outs.append(acc)
    return outs


def deep_chain_program(rng):
    """Seven dense layers each followed by a cubic tanh: depth 21, more than a 20-level chain
    holds (compiled with max_depth=20 it gets one bootstrap)."""
    from ciphernav.fhe import program as P

    cube = dict(coeffs=[0.0, 0.9, 0.0, -0.1], interval=(-2, 2), replaces="tanh")
    ops = []
    for i in range(7):
        ops += [P.dense(f"d{i}", rng.normal(0, 0.4, (8, 8)), rng.normal(0, 0.1, 8)),
                P.poly(f"c{i}", **cube)]
    return P.Program((8,), ops + [P.output()])


@pytest.fixture(scope="session")
def deep_chain():
    """`deep_chain_program`: a Program from a numpy Generator."""
    return deep_chain_program


@pytest.fixture
def simulate():
    """The plain simulator of a linear plan (checks layouts and BSGS without encryption)."""
    return simulate_linear


@pytest.fixture(scope="module")
def tiny_context(insecure_ckks):
    """A small insecure context of depth 8 with keys for rotations 1..8 and their negatives."""
    from ciphernav.fhe import backend

    params = backend.CKKSParams(insecure_ckks.ring_dim, 8, 40, 52, insecure_ckks.security_level)
    ctx = backend.Context.create(params)
    keys = ctx.keygen()
    return ctx, keys
