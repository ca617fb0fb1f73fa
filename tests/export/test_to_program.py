import numpy as np
import pytest
import torch
from torch import nn

from ciphernav.export.to_program import ExportError, export_layers, leaf_layers
from ciphernav.fhe import plain


def _net(seed: int) -> nn.Sequential:
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(1, 4, 4, 2), nn.BatchNorm2d(4), nn.ReLU(), nn.Flatten(),
        nn.Linear(4 * 5 * 7, 16), nn.BatchNorm1d(16), nn.ReLU(),
        nn.Linear(16, 8), nn.Tanh(), nn.Linear(8, 2),
    )
    net.train()
    with torch.no_grad():
        net(torch.rand(64, 1, 12, 16))  # fill the BatchNorm running statistics
    return net.eval()


def test_exported_program_matches_torch_with_exact_and_approximate_activations():
    net = _net(0)
    rng = np.random.default_rng(0)
    calib = rng.random((64, 1, 12, 16))
    program, report = export_layers(leaf_layers(net), (1, 12, 16), calib)
    assert [op.kind for op in program.ops] == [
        "conv2d", "relu_compare", "flatten", "dense", "relu_compare", "dense", "poly", "dense",
        "output"]
    x = rng.random((1, 12, 16))
    want = net(torch.as_tensor(x[None], dtype=torch.float32))[0].detach().numpy()
    np.testing.assert_allclose(plain.run_exact(program, x), want, atol=1e-4)
    np.testing.assert_allclose(plain.run(program, x).output, want, atol=0.05)
    assert {layer["replaces"] for layer in report.layers} == {"relu", "tanh"}


def test_tanh_with_inputs_beyond_two_gets_a_fitted_polynomial():
    lin = nn.Linear(1, 1)
    with torch.no_grad():
        lin.weight.fill_(4.0)
        lin.bias.zero_()
    calib = np.linspace(-1, 1, 101)[:, None]
    program, report = export_layers([lin, nn.Tanh()], (1,), calib)
    tanh = report.layers[0]
    assert tanh["approximation"].startswith("Chebyshev") and tanh["max_error"] < 1e-3
    x = np.array([0.7])
    assert abs(plain.run(program, x).output[0] - np.tanh(2.8)) < 1e-3


def test_a_wider_tanh_margin_widens_only_the_tanh_interval_and_keeps_its_error():
    calib = np.linspace(-4, 4, 81)[:, None]
    narrow, _ = export_layers([nn.ReLU(), nn.Tanh()], (1,), calib)
    wide, _ = export_layers([nn.ReLU(), nn.Tanh()], (1,), calib, tanh_margin=1.5)
    assert wide.ops[0].attrs["scale"] == narrow.ops[0].attrs["scale"] == pytest.approx(4 * 1.1)
    assert narrow.ops[1].attrs["interval"][1] == pytest.approx(4 * 1.1)
    assert wide.ops[1].attrs["interval"][1] == pytest.approx(4 * 1.5)


def test_a_wider_tanh_margin_keeps_inputs_beyond_the_calibration_right():
    calib = np.linspace(-4, 4, 81)[:, None]
    narrow, _ = export_layers([nn.Tanh()], (1,), calib)
    wide, report = export_layers([nn.Tanh()], (1,), calib, tanh_margin=1.5)
    assert report.layers[0]["max_error"] < 1e-3
    x = np.array([5.5])  # outside the narrow fit's interval [-4.4, 4.4], inside [-6, 6]
    with pytest.warns(RuntimeWarning, match="tanh1: 1"):
        narrow_y = plain.run(narrow, x).output[0]
    assert abs(plain.run(wide, x).output[0] - np.tanh(5.5)) < 1e-3
    assert abs(narrow_y - np.tanh(5.5)) > 1e-2


def test_tanh_inside_two_keeps_the_paper_polynomial():
    calib = np.linspace(-1.5, 1.5, 51)[:, None]
    _, report = export_layers([nn.Tanh()], (1,), calib)
    assert report.layers[0]["approximation"].startswith("paper")


def test_unsupported_layer_is_refused_by_name():
    with pytest.raises(ExportError, match="Sigmoid"):
        export_layers([nn.Sigmoid()], (3,), np.zeros((2, 3)))


def test_calibration_of_wrong_shape_is_refused():
    with pytest.raises(ExportError, match="calibration"):
        export_layers([nn.Linear(3, 2)], (3,), np.zeros((2, 4)))


def test_trained_polynomial_activation_keeps_its_coefficients():
    from ciphernav.models.poly import PolyActivation

    act = PolyActivation([0.1, 0.5, 0.25], (-3.0, 3.0), learnable=False, name="quadratic")
    calib = np.linspace(-2, 2, 41)[:, None]
    program, report = export_layers([act], (1,), calib)
    x = np.array([1.5])
    assert abs(plain.run(program, x).output[0] - (0.1 + 0.75 + 0.25 * 2.25)) < 1e-6
    assert report.layers[0]["inside_fraction"] == 1.0
