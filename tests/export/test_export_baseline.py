"""Export gives the Programs and reports recorded before torch layers mapped to ops by a table.

`data/export_baseline.json` holds what `export_layers` gave on the tree of commit aaf5afc (one
isinstance chain in `export_layers`), with one torch thread: a conv network with BatchNorms,
ReLUs, tanhs, dropout and identity layers at two margin settings, a tanh fitted by Chebyshev
interpolation and a trained polynomial activation. It first held SHA-256s of the arrays, which
broke on another CPU: float32 sums (BatchNorm statistics, hence folded biases and calibrated
ranges) differ there in the last bits. It now holds the values, recorded again from aaf5afc's
tree on the new machine (2026-12-19), where they were bit for bit what today's tree gives.
Structure (kinds, names, approximations, depths, comparator stages) must be equal; numbers
within a relative 1e-5 (float32 rounding, not a change of method).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn

from ciphernav.export.to_program import export_layers, leaf_layers
from ciphernav.models.poly import PolyActivation

BASELINE = json.loads((Path(__file__).parent / "data" / "export_baseline.json").read_text())


RTOL, ATOL = 1e-5, 1e-7


def _canon(obj):
    return json.loads(json.dumps(obj, default=lambda v: float(v) if np.isscalar(v) else list(v)))


def _record(program, report) -> dict:
    return {"input_shape": list(program.input_shape),
            "ops": [{"kind": op.kind, "name": op.name, "attrs": _canon(op.attrs),
                     "arrays": {k: {"shape": list(np.shape(v)),
                                    "values": np.asarray(v, np.float64).ravel().tolist()}
                                for k, v in op.arrays.items()},
                     "input_range": None if op.input_range is None
                     else [float(v) for v in op.input_range]} for op in program.ops],
            "report": _canon(report.layers)}


def _net() -> nn.Sequential:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(1, 4, 4, 2), nn.BatchNorm2d(4), nn.ReLU(), nn.Flatten(),
                        nn.Linear(4 * 5 * 7, 16), nn.BatchNorm1d(16), nn.ReLU(), nn.Dropout(),
                        nn.Linear(16, 8), nn.Tanh(), nn.Identity(), nn.Linear(8, 2), nn.Tanh())
    net.train()
    with torch.no_grad():
        net(torch.rand(64, 1, 12, 16))
    return net.eval()


def _export(case: str):
    calib = np.random.default_rng(0).random((64, 1, 12, 16))
    if case == "conv_net":
        return export_layers(leaf_layers(_net()), (1, 12, 16), calib)
    if case == "conv_net_wide_tanh":
        return export_layers(leaf_layers(_net()), (1, 12, 16), calib, margin=1.3,
                             tanh_margin=2.5, relu_target_mae=0.01)
    if case == "fitted_tanh":
        lin = nn.Linear(1, 1)
        with torch.no_grad():
            lin.weight.fill_(4.0)
            lin.bias.zero_()
        return export_layers([lin, nn.Tanh()], (1,), np.linspace(-1, 1, 101)[:, None])
    act = PolyActivation([0.1, 0.5, 0.25], (-3.0, 3.0), learnable=False, name="quadratic")
    return export_layers([act, nn.ReLU()], (1,), np.linspace(-2, 2, 41)[:, None])


@pytest.fixture
def one_torch_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("case", sorted(BASELINE))
def test_export_is_the_recorded_one(case, one_torch_thread):
    _assert_close(_record(*_export(case)), BASELINE[case], case)


def _assert_close(got, want, where: str) -> None:
    """Equal structure and strings; numbers within RTOL/ATOL."""
    if isinstance(want, dict):
        assert isinstance(got, dict) and sorted(got) == sorted(want), where
        for k in want:
            _assert_close(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), where
        if want and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in want):
            np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL, err_msg=where)
        else:
            for i, (g, w) in enumerate(zip(got, want)):
                _assert_close(g, w, f"{where}[{i}]")
    elif isinstance(want, float):
        np.testing.assert_allclose(got, want, rtol=RTOL, atol=ATOL, err_msg=where)
    else:
        assert got == want, where
