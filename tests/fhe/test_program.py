import json

import numpy as np
import pytest

from ciphernav.fhe import program as P


def small_program() -> P.Program:
    rng = np.random.default_rng(0)
    return P.Program((1, 6, 6), [
        P.conv2d("c", rng.normal(size=(2, 1, 3, 3)), np.zeros(2), 1, 1, input_range=(0, 1)),
        P.relu_compare("r", 3.0, [list(P_) for P_ in ([0, 1.5, 0, -0.5],)]),
        P.flatten("f"),
        P.dense("d", rng.normal(size=(3, 72)), np.ones(3)),
        P.poly("t", [0, 1, 0, -0.3], (-2, 2), replaces="tanh", max_error=0.01),
        P.output(),
    ])


def test_shapes_follow_the_ops():
    assert small_program().shapes() == [(2, 6, 6), (2, 6, 6), (72,), (3,), (3,), (3,)]


def test_save_load_round_trip(tmp_path):
    prog = small_program()
    P.save(prog, tmp_path)
    back = P.load(tmp_path)
    assert [op.name for op in back.ops] == [op.name for op in prog.ops]
    assert np.array_equal(back.ops[0].arrays["weight"], prog.ops[0].arrays["weight"])
    assert back.ops[0].input_range == (0.0, 1.0)
    assert back.ops[4].attrs == prog.ops[4].attrs


def test_other_format_version_is_refused(tmp_path):
    P.save(small_program(), tmp_path)
    doc = json.loads((tmp_path / "program.json").read_text())
    doc["format_version"] = P.FORMAT_VERSION + 1
    (tmp_path / "program.json").write_text(json.dumps(doc))
    with pytest.raises(P.ProgramError, match="format version"):
        P.load(tmp_path)


def test_malformed_programs_are_refused(tmp_path):
    P.save(small_program(), tmp_path)
    (tmp_path / "weights.npz").write_bytes(b"not an npz")
    with pytest.raises(P.ProgramError):
        P.load(tmp_path)
    bad = small_program()
    bad.ops[3].arrays["weight"] = np.zeros((3, 71))
    with pytest.raises(P.ProgramError, match="do not fit"):
        bad.validate()
    with pytest.raises(P.ProgramError, match="end with"):
        P.Program((3,), [P.dense("d", np.eye(3), np.zeros(3))]).validate()
