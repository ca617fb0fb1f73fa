"""A plan student (the FHE-aware student answering K commands) exports and compiles to a
leveled Program, and runs encrypted on the insecure ring as its plaintext oracle does."""

import numpy as np
import pytest
import torch

from ciphernav.export.to_program import export_layers, leaf_layers
from ciphernav.fhe import compile as C
from ciphernav.fhe import execute as E
from ciphernav.fhe import plain
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.sim.latency import as_plan

SHAPE = (1, 12, 36)
K = 6


@pytest.mark.parametrize(("fc2", "kernel", "depth"), [(True, 8, 8), (False, 6, 5)])
def test_a_plan_student_compiles_leveled_and_its_encrypted_plan_matches_the_oracle(
        insecure_ckks, fc2, kernel, depth):
    torch.manual_seed(0)
    net = FHEStudent(filters=2, kernel=kernel, stride=4, hidden=8, latent=8, action_dim=2 * K,
                     input_shape=SHAPE, slots=2048, fc2=fc2)
    net.train()
    with torch.no_grad():
        net(torch.rand(64, *SHAPE))  # BatchNorm statistics
    net.eval()
    calib = np.random.default_rng(0).random((32, *SHAPE))
    program, _ = export_layers(leaf_layers(net), SHAPE, calib)
    assert program.shapes()[-1] == (2 * K,)
    plan = C.compile(program, insecure_ckks)
    assert not any(row["step"] == "bootstrap" for row in plan.summary()["steps"])
    assert plan.depth == net.depth() == depth
    ctx = E.make_context(plan)
    keys = E.make_keys(ctx, plan)
    x = np.random.default_rng(1).random(SHAPE)
    res = E.run(ctx, plan, E.encrypt_input(ctx, plan, keys.public, x), key_tag=ctx.key_tag(keys))
    got = E.decrypt_output(ctx, plan, keys.secret, res.outputs)
    want = plain.run(program, x).output
    np.testing.assert_allclose(got, want, atol=1e-4)
    with torch.no_grad():
        torch_out = net(torch.as_tensor(x[None], dtype=torch.float32))[0].numpy()
    np.testing.assert_allclose(want, torch_out, atol=1e-3)
    assert as_plan(got).shape == (K, 2)
