import numpy as np
import pytest

from ciphernav.fhe import backend, plain, polys
from ciphernav.fhe import compile as C
from ciphernav.fhe import execute as E
from ciphernav.fhe import program as P
from ciphernav.fhe.ops.linear import LinearStep


def tiny_network() -> P.Program:
    """conv -> ReLU -> dense -> ReLU -> dense -> tanh -> dense, scales calibrated on data."""
    rng = np.random.default_rng(0)
    conv = P.conv2d("conv", rng.normal(0, 0.3, (4, 1, 3, 3)), rng.normal(0, 0.1, 4), 2)
    fc1 = P.dense("fc1", rng.normal(0, 0.15, (16, 132)), rng.normal(0, 0.1, 16))
    fc2 = P.dense("fc2", rng.normal(0, 0.3, (8, 16)), rng.normal(0, 0.1, 8))
    head = P.dense("head", rng.normal(0, 0.3, (2, 8)), np.zeros(2))
    xs = rng.random((32, 1, 8, 24))
    comp = [list(polys.cheon_g(3))] + [list(polys.cheon_f(3))] * 2

    def scale(ops):
        prog = P.Program((1, 8, 24), ops + [P.output("o")])
        return 1.2 * max(np.abs(plain.run(prog, x, warn=False).output).max() for x in xs)

    ops = [conv]
    ops.append(P.relu_compare("relu1", scale(ops), comp))
    ops += [P.flatten("flat"), fc1]
    ops.append(P.relu_compare("relu2", scale(ops), comp))
    ops += [fc2, P.poly("tanh", list(polys.TANH_PAPER), (-2, 2), replaces="tanh"), head,
            P.output()]
    return P.Program((1, 8, 24), ops)


@pytest.fixture(scope="module")
def session(insecure_ckks):
    prog = tiny_network()
    plan = C.compile(prog, insecure_ckks)
    ctx = E.make_context(plan)
    return prog, plan, ctx, E.make_keys(ctx, plan)


def test_end_to_end_encrypted_run_matches_the_oracle_layer_by_layer(session):
    prog, plan, ctx, keys = session
    x = np.random.default_rng(5).random((1, 8, 24))
    ref = plain.run(prog, x, keep_layers=True)
    res = E.run(ctx, plan, E.encrypt_input(ctx, plan, keys.public, x),
                key_tag=ctx.key_tag(keys), secret_key=keys.secret)
    for name, want in ref.layers.items():
        if name in res.values:
            assert np.abs(res.values[name] - want).max() < 1e-4, name
    out = E.decrypt_output(ctx, plan, keys.secret, res.outputs)
    assert np.abs(out - ref.output).max() < 1e-4
    assert set(res.times) >= {"conv", "relu1", "fc1", "head"}


def test_server_side_run_from_serialised_public_material(session):
    prog, plan, ctx, keys = session
    x = np.random.default_rng(6).random((1, 8, 24))
    server = backend.context_from_bytes(backend.context_to_bytes(ctx), plan.params)
    backend.rotation_keys_from_bytes(backend.rotation_keys_to_bytes(keys))
    wire = [backend.ciphertext_to_bytes(c) for c in E.encrypt_input(ctx, plan, keys.public, x)]
    res = E.run(server, plan, [backend.ciphertext_from_bytes(b) for b in wire])
    back = [backend.ciphertext_from_bytes(backend.ciphertext_to_bytes(c)) for c in res.outputs]
    out = E.decrypt_output(ctx, plan, keys.secret, back)
    assert np.abs(out - plain.run(prog, x).output).max() < 1e-4
    zero = server.exact_zero(backend.public_key_from_bytes(backend.public_key_to_bytes(keys)),
                             plan.input_level)
    rehomed = E.run(server, plan, [backend.ciphertext_from_bytes(b) for b in wire], zero=zero)
    out = E.decrypt_output(ctx, plan, keys.secret, rehomed.outputs)
    assert np.abs(out - plain.run(prog, x).output).max() < 1e-4


def test_wrong_frame_shape_count_and_key_are_refused(session):
    prog, plan, ctx, keys = session
    with pytest.raises(E.ExecutionError, match="shape"):
        E.encrypt_input(ctx, plan, keys.public, np.zeros((1, 8, 23)))
    cts = E.encrypt_input(ctx, plan, keys.public, np.zeros((1, 8, 24)))
    with pytest.raises(E.ExecutionError, match="ciphertext"):
        E.run(ctx, plan, cts + cts)
    other = ctx.keygen()
    with pytest.raises(E.ExecutionError, match="another key"):
        E.run(ctx, plan, [ctx.encrypt(other.public, np.zeros(ctx.slots))],
              key_tag=ctx.key_tag(keys), zero=ctx.exact_zero(keys.public, plan.input_level))
    with pytest.raises(E.ExecutionError, match="level"):
        E.run(ctx, plan, [ctx.encrypt(keys.public, np.zeros(ctx.slots), 3)])


def test_quadratic_activation_costs_one_level_and_matches_the_oracle(insecure_ckks):
    rng = np.random.default_rng(2)
    prog = P.Program((12,), [
        P.dense("d1", rng.normal(size=(6, 12)), rng.normal(size=6)),
        P.poly("q", [0.1, -0.4, -0.3], (-5, 5), input_scale=0.5, replaces="square"),
        P.dense("d2", rng.normal(size=(3, 6)), np.zeros(3)), P.output()])
    plan = C.compile(prog, insecure_ckks)
    assert plan.depth == 3
    ctx = E.make_context(plan)
    keys = E.make_keys(ctx, plan)
    x = rng.random(12)
    res = E.run(ctx, plan, E.encrypt_input(ctx, plan, keys.public, x), secret_key=keys.secret)
    ref = plain.run(prog, x, keep_layers=True)
    assert np.abs(res.values["q"] - ref.layers["q"]).max() < 1e-5
    assert np.abs(E.decrypt_output(ctx, plan, keys.secret, res.outputs) - ref.output).max() < 1e-5


def test_prepared_plaintexts_leave_nothing_to_encode_during_a_run(session):
    prog, plan, ctx, keys = session
    ctx.clear_plaintexts()
    n = E.prepare(ctx, plan)
    assert n >= sum(s.linear.map.num_diagonals for s in plan.steps if isinstance(s, LinearStep))
    x = np.random.default_rng(7).random((1, 8, 24))
    res = E.run(ctx, plan, E.encrypt_input(ctx, plan, keys.public, x))
    # only the rescales' zero plaintexts may be new; no diagonal or bias is encoded again
    new = {k for k in ctx._plaintexts if k[0] != ("zero",)}
    assert len(new) == n
    out = E.decrypt_output(ctx, plan, keys.secret, res.outputs)
    assert np.abs(out - plain.run(prog, x).output).max() < 1e-4


def test_a_program_deeper_than_the_chain_is_bootstrapped_and_matches_the_oracle(insecure_ckks,
                                                                                 deep_chain):
    # ring 2^12, NO SECURITY (tests only): a chain of 20 levels, 16 of them per bootstrap
    from dataclasses import replace

    rng = np.random.default_rng(9)
    prog = deep_chain(rng)
    cfg = replace(insecure_ckks, max_depth=20)
    plan = C.compile(prog, cfg)
    boots = [s for s in plan.steps if s.kind == "bootstrap"]
    assert len(boots) == 1 and boots[0].boot_slots == 8
    assert plan.params.bootstrap.slots == (8,) and plan.depth == 21
    ctx = E.make_context(plan)
    keys = E.make_keys(ctx, plan)
    x = rng.random(8)
    res = E.run(ctx, plan, E.encrypt_input(ctx, plan, keys.public, x))
    out = E.decrypt_output(ctx, plan, keys.secret, res.outputs)
    assert np.abs(out - plain.run(prog, x).output).max() < 5e-3
