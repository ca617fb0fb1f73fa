from dataclasses import replace

import numpy as np
import pytest

from ciphernav.config import CKKSConfig
from ciphernav.fhe import backend, polys
from ciphernav.fhe import compile as C
from ciphernav.fhe import program as P
from ciphernav.fhe.ops.linear import LinearStep


def fhe_aware(width: int = 64) -> P.Program:
    """Conv + quadratic/odd-cubic activations, no comparator (FHE-aware student style)."""
    rng = np.random.default_rng(0)
    sq = dict(coeffs=[0.0, 0.5, 0.25], interval=(-4, 4), replaces="square-ish")
    cube = dict(coeffs=[0.0, 0.9, 0.0, -0.05], interval=(-3, 3), replaces="tanh")
    return P.Program((1, 50, 150), [
        P.conv2d("conv", rng.normal(0, 0.05, (20, 1, 8, 8)), np.zeros(20), 4),
        P.poly("act1", **sq), P.flatten("flat"),
        P.dense("fc1", rng.normal(0, 0.01, (width, 20 * 11 * 36)), np.zeros(width)),
        P.poly("act2", **sq),
        P.dense("fc2", rng.normal(0, 0.1, (64, width)), np.zeros(64)), P.poly("act3", **cube),
        P.dense("fc3", rng.normal(0, 0.1, (64, 64)), np.zeros(64)), P.poly("act4", **cube),
        P.dense("head", rng.normal(0, 0.1, (2, 64)), np.zeros(2)), P.output(),
    ])


def test_default_parameters_are_128_bit_and_smallest_ring():
    plan = C.compile(fhe_aware())
    assert plan.params.security_level == "HEStd_128_classic"
    assert plan.depth == 5 + 2 * 1 + 2 * 2 and plan.input_level == 0
    assert plan.params.ring_dim == 1 << 15
    smaller = C.choose_params(plan.depth, CKKSConfig(max_ring_dim=1 << 14))
    assert smaller is None or smaller.ring_dim >= plan.params.ring_dim


def test_low_degree_polys_cost_one_or_two_levels():
    prog = fhe_aware()
    plan = C.compile(prog)
    depth = {prog.ops[s.op].name: s.depth for s in plan.steps if s.kind in ("poly", "square")}
    assert depth == {"act1": 1, "act2": 1, "act3": 2, "act4": 2}
    assert C.choose_params(8, CKKSConfig()).ring_dim == 1 << 14


def test_scaling_is_the_largest_that_keeps_the_ring():
    p = C.choose_params(6, CKKSConfig())
    assert p.ring_dim == 1 << 14
    s = p.scaling_bits + 1
    bigger = backend.CKKSParams(0, 6, s, s + 12, p.security_level, p.num_large_digits)
    assert backend.smallest_ring(bigger) > p.ring_dim


def test_lazy_giant_sums_are_chosen_only_while_the_key_set_fits_lazy_key_bytes(insecure_ckks):
    lazy = C.compile(fhe_aware(), insecure_ckks)
    horner = C.compile(fhe_aware(), replace(insecure_ckks, lazy_key_bytes=0))
    forms = [s.linear.lazy for s in lazy.steps if isinstance(s, LinearStep)]
    assert any(forms)
    assert not any(s.linear.lazy for s in horner.steps if isinstance(s, LinearStep))
    assert len(horner.rotations) < len(lazy.rotations)


def test_a_chain_too_long_at_33_bits_fits_the_largest_ring_at_the_floor_without_bootstrap():
    cfg = CKKSConfig()
    at_min = backend.CKKSParams(0, 48, cfg.min_scaling_bits, cfg.min_scaling_bits + 12,
                                cfg.security_level, 6)
    assert (backend.smallest_ring(at_min) or 1 << 20) > cfg.max_ring_dim
    p = C.choose_params(48, cfg)
    assert p.ring_dim == cfg.max_ring_dim and p.bootstrap is None
    assert cfg.key_budget_scaling_bits <= p.scaling_bits < cfg.min_scaling_bits
    assert backend.smallest_ring(p) == p.ring_dim
    assert C.choose_params(60, cfg) is None


def test_a_key_budget_trades_scaling_for_fewer_digits_on_the_same_secure_ring():
    p = C.choose_params(12, CKKSConfig())
    keys = 100
    full = keys * backend.key_switching_key_bytes(p)
    assert C.fit_key_budget(p, keys, CKKSConfig(max_key_bytes=full)) == p
    budget = int(0.7 * full)
    q = C.fit_key_budget(p, keys, CKKSConfig(max_key_bytes=budget))
    assert (q.ring_dim, q.depth, q.security_level) == (p.ring_dim, p.depth, p.security_level)
    assert keys * backend.key_switching_key_bytes(q) <= budget
    assert CKKSConfig().key_budget_scaling_bits <= q.scaling_bits < p.scaling_bits
    assert backend.smallest_ring(q) == p.ring_dim
    # no digit count holds one more scaling bit on this ring within the budget
    s = q.scaling_bits + 1
    for d in (2, 3, 4, 5, 6):
        up = backend.CKKSParams(p.ring_dim, q.depth, s, min(60, s + 12), q.security_level, d)
        assert (keys * backend.key_switching_key_bytes(up) > budget
                or backend.smallest_ring(up) != p.ring_dim)


def test_rotation_keys_are_exactly_those_of_the_layers(insecure_ckks):
    plan = C.compile(fhe_aware(), replace(insecure_ckks, ring_dim=1 << 14))
    need = set()
    for s in plan.steps:
        if isinstance(s, LinearStep):
            need |= s.linear.rotations()
    assert set(plan.rotations) == need and 0 not in need


def test_activation_scaling_is_folded_into_the_previous_layer(insecure_ckks):
    rng = np.random.default_rng(0)
    w = rng.normal(size=(4, 3))
    prog = P.Program((3,), [P.dense("d", w, np.ones(4)),
                            P.relu_compare("r", 5.0, [list(polys.cheon_f(2))]),
                            P.dense("e", np.eye(4), np.zeros(4)), P.output()])
    plan = C.compile(prog, insecure_ckks)
    assert [s.kind for s in plan.steps] == ["linear", "relu", "linear"]
    assert plan.decode[0][:2] == (pytest.approx(0.2), 0.0)
    assert plan.decode[1][:2] == (pytest.approx(0.2), 0.0)
    assert plan.decode[2][:2] == (1.0, 0.0)


def fhe_student() -> P.Program:
    """The FHE-aware student of models.fhe_student: conv+quad, dense 7920->64+quad, cubic."""
    rng = np.random.default_rng(1)
    quad = dict(coeffs=[0.47, 0.5, 0.09], interval=(-4, 4), replaces="relu")
    cube = dict(coeffs=[0.0, 0.85, 0.0, -0.07], interval=(-2, 2), replaces="tanh")
    return P.Program((1, 50, 150), [
        P.conv2d("conv", rng.normal(0, 0.05, (20, 1, 8, 8)), np.zeros(20), 4),
        P.poly("act1", **quad), P.flatten("flat"),
        P.dense("fc1", rng.normal(0, 0.01, (64, 7920)), np.zeros(64)), P.poly("act2", **quad),
        P.dense("fc2", rng.normal(0, 0.1, (64, 64)), np.zeros(64)), P.poly("act3", **cube),
        P.dense("head", rng.normal(0, 0.1, (2, 64)), np.zeros(2)), P.output(),
    ])


def test_the_fhe_student_fits_ring_2_14_at_128_bit_with_depth_8():
    plan = C.compile(fhe_student())
    assert plan.depth == 8 and plan.params.depth == 8 and plan.input_level == 0
    assert plan.params.ring_dim == 1 << 14 and plan.params.security_level == "HEStd_128_classic"
    assert plan.params.bootstrap is None and plan.input_layout.num_cts == 1
    fc1 = next(s for s in plan.steps if s.op is not None and plan.program.ops[s.op].name == "fc1")
    # rectangular diagonals: 64 per input ciphertext, then log2(8192 / 64) rotate-and-sum steps
    assert fc1.linear.map.num_diagonals == 64 * fc1.linear.map.in_cts
    assert len(fc1.linear.map.fold) == 7


def test_dense_forms_are_chosen_for_the_chain_not_layer_by_layer(insecure_ckks):
    from ciphernav.fhe.kernels.dense import linear_cost, plan_dense

    rng = np.random.default_rng(4)
    dims = [64, 64, 64, 64, 2]
    ops = [P.dense(f"d{i}", rng.normal(0, 0.1, (o, n)), np.zeros(o))
           for i, (n, o) in enumerate(zip(dims[:-1], dims[1:]))]
    prog = P.Program((64,), ops + [P.output()])
    plan = C.compile(prog, insecure_ckks)
    chosen = sum(linear_cost(s.linear) for s in plan.steps if isinstance(s, LinearStep))
    layout, greedy = plan.input_layout, 0.0
    for op in ops:
        lp = plan_dense(layout, op.arrays["weight"], op.arrays["bias"])
        greedy += linear_cost(lp)
        layout = lp.map.out
    assert chosen <= greedy
