"""Each shipped Program is the compilation of the model file shipped beside it: in plaintext it
computes that network's outputs (the FHE-aware students' activations are polynomials, so
exactly, up to the folding's rounding), at 128-bit, in the world it was calibrated in."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import torch

from ciphernav.fhe import plain, program
from ciphernav.models.files import load_model
from ciphernav.sim.obstacle_nav import ObstacleNavEnv

ASSETS = Path(str(resources.files("ciphernav") / "assets"))
PAIRS = [  # model file, its Program, the world it was calibrated in, commands per answer
    ("student_fhe.pt", "programs/student_fhe", "builtin", 1),
    ("realtime/student_fhe_plan20.pt", "realtime/programs/student_fhe_plan20", "builtin", 20),
    ("pyflyt/student_fhe.pt", "pyflyt/programs/student_fhe_pyflyt", "pyflyt", 1),
    ("pyflyt/student_fhe_plan20.pt", "pyflyt/programs/student_fhe_pyflyt_plan20", "pyflyt", 20),
]


def _frames(n: int) -> np.ndarray:
    """Camera frames of a built-in world (the PyFlyt world's have the same space): the
    calibrated intervals hold for them, not for noise."""
    env = ObstacleNavEnv()
    obs, _ = env.reset(seed=3)
    out = [obs]
    for _ in range(n - 1):
        obs, *_ = env.step(np.array([0.4, -0.2]))
        out.append(obs)
    return np.stack(out).astype(np.float64)


@pytest.mark.parametrize(("model", "folder", "world", "plan"), PAIRS)
def test_a_shipped_program_computes_the_shipped_model_beside_it(model, folder, world, plan):
    net, _ = load_model(ASSETS / model, kind="fhe_student")
    prog = program.load(ASSETS / folder)
    export = json.loads((ASSETS / folder / "export.json").read_text())
    assert export.get("calibration_world", "builtin") == world  # older records: built-in only
    assert prog.ckks["security_level"] == "HEStd_128_classic"
    frames = _frames(3) / 255.0
    with torch.no_grad():
        want = net(torch.as_tensor(frames, dtype=torch.float32)).numpy()
    got = np.stack([plain.run(prog, x, warn=False).output.reshape(-1) for x in frames])
    assert got.shape == (3, 2 * plan)
    np.testing.assert_allclose(got, want, atol=1e-3)
