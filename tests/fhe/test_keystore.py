import numpy as np

from ciphernav.fhe import backend, execute
from ciphernav.fhe import program as prog
from ciphernav.fhe.compile import compile as compile_program
from ciphernav.fhe.evaluation import evaluate_encrypted
from ciphernav.fhe.keystore import write_layer_keys


def _program(seed: int) -> prog.Program:
    rng = np.random.default_rng(seed)
    ops = [prog.flatten("flat"),
           prog.dense("d1", rng.normal(0, 0.3, (16, 24)), rng.normal(0, 0.1, 16)),
           prog.poly("sq", [0.1, 0.5, 0.2], (-4.0, 4.0), replaces="square"),
           prog.dense("d2", rng.normal(0, 0.3, (2, 16)), np.zeros(2)),
           prog.output()]
    return prog.Program((1, 4, 6), ops)


def test_key_files_give_the_same_outputs_as_resident_keys(insecure_ckks, tmp_path):
    program = _program(0)
    frames = np.random.default_rng(1).random((2, 1, 4, 6))
    resident = evaluate_encrypted(program, frames, config=insecure_ckks, per_layer=False)
    on_disk = evaluate_encrypted(program, frames, config=insecure_ckks, per_layer=False,
                                 key_folder=tmp_path / "keys")
    assert np.abs(np.array(on_disk["encrypted_outputs"])
                  - np.array(resident["encrypted_outputs"])).max() < 1e-4
    assert on_disk["r2_vs_plain"] > 0.999
    files = sorted((tmp_path / "keys").glob("rot*.keys"))
    per = on_disk["rotation_keys_per_layer"]
    assert per["files"] == len(files) == on_disk["params"]["rotation_keys"]
    assert per["total_bytes"] == sum(f.stat().st_size for f in files)
    assert 0 < per["largest_layer_bytes"] < per["total_bytes"]
    assert resident["rotation_keys_per_layer"] is None


def test_only_the_running_layers_rotation_keys_are_resident(insecure_ckks, tmp_path):
    plan = compile_program(_program(2), insecure_ckks)
    ctx = execute.make_context(plan)
    keys = ctx.keygen()
    layer_keys = write_layer_keys(ctx, keys, plan, tmp_path)
    tag = ctx.key_tag(keys)

    def resident() -> set[int]:
        return set(ctx.cc.GetExistingEvalAutomorphismKeyIndices(tag))

    assert resident() == set()
    assert set(layer_keys.files) == set(plan.rotations)  # one file per key, none twice
    seen = {}

    def hook(i, step):
        layer_keys.before_step(i, step)
        if step.kind == "linear":
            seen[i] = resident()

    x = np.random.default_rng(3).random((1, 4, 6))
    cts = execute.encrypt_input(ctx, plan, keys.public, x)
    out = execute.run(ctx, plan, cts, key_tag=tag, before_step=hook)
    got = execute.decrypt_output(ctx, plan, keys.secret, out.outputs)
    assert np.all(np.isfinite(got))
    linear = [i for i, s in enumerate(plan.steps) if s.kind == "linear"]
    assert set(seen) == set(linear)
    for i in linear:
        want = {ctx.cc.FindAutomorphismIndex(r) for r in plan.steps[i].linear.rotations()}
        assert seen[i] == want
    backend.clear_eval_keys(ctx.cc)
