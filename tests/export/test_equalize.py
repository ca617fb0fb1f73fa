import numpy as np
import pytest
import torch
from torch import nn

from ciphernav.export.equalize import HEADROOM, channel_scales, equalise_relus
from ciphernav.export.to_program import calibrate, export_layers, leaf_layers
from ciphernav.fhe import plain, polys


def _net(seed: int) -> nn.Sequential:
    """Conv-BN-ReLU-Flatten-Linear, Linear-ReLU-Linear, and a ReLU no linear map follows."""
    torch.manual_seed(seed)
    net = nn.Sequential(
        nn.Conv2d(1, 4, 4, 2), nn.BatchNorm2d(4), nn.ReLU(), nn.Flatten(),
        nn.Linear(4 * 5 * 7, 16), nn.ReLU(), nn.Linear(16, 8), nn.ReLU(), nn.Tanh(),
        nn.Linear(8, 2),
    )
    with torch.no_grad():  # channels of very different widths, as trained networks have
        net[0].weight.mul_(torch.tensor([1.0, 0.1, 0.3, 2.0]).reshape(-1, 1, 1, 1))
        net[4].weight.mul_(torch.logspace(-1, 0, 16).reshape(-1, 1))
    net.train()
    with torch.no_grad():
        net(torch.rand(64, 1, 12, 16))  # fill the BatchNorm running statistics
    return net.eval()


def test_equalised_layers_compute_the_same_function_and_leave_the_originals_alone():
    net = _net(0)
    layers = leaf_layers(net)
    before = [m.weight.detach().clone() for m in layers if hasattr(m, "weight")]
    calib = np.random.default_rng(0).random((64, 1, 12, 16))
    eq = equalise_relus(layers, calibrate(layers, calib))
    x = np.random.default_rng(1).random((8, 1, 12, 16))
    np.testing.assert_allclose(calibrate(eq.layers, x)[-1], calibrate(layers, x)[-1],
                               rtol=1e-4, atol=1e-5)
    after = [m.weight.detach() for m in layers if hasattr(m, "weight")]
    assert all(torch.equal(a, b) for a, b in zip(before, after))
    # the conv's and the first dense's ReLUs; the third has a Tanh after it, not a linear map
    assert sorted(eq.scales) == [2, 5]


def test_a_channel_scale_is_headroom_times_its_range_never_above_the_layer_range():
    seen = np.zeros((3, 3, 2))
    seen[0, :, 0] = [10.0, 1.0, 6.0]
    seen[1, :, 1] = [-4.0, -0.5, 0.0]
    np.testing.assert_allclose(channel_scales(seen), [10.0, HEADROOM * 1.0, 10.0])


def test_equalised_channels_span_the_scales_chosen_for_them():
    net = _net(2)
    layers = leaf_layers(net)
    calib = np.random.default_rng(2).random((64, 1, 12, 16))
    eq = equalise_relus(layers, calibrate(layers, calib))
    seen = calibrate(eq.layers, calib)[2]
    widths = np.abs(seen).max(axis=(0, 2, 3))
    original = np.abs(calibrate(layers, calib)[2]).max(axis=(0, 2, 3))
    np.testing.assert_allclose(widths * eq.scales[2], original, rtol=1e-5)
    assert widths.max() == pytest.approx(1.0, rel=1e-5)


def test_comparator_error_is_counted_in_the_units_given():
    x = np.random.default_rng(3).uniform(-1, 1, 20_000)
    plain_choice = polys.choose_comparator(x, 1.1, 0.005)
    doubled = polys.choose_comparator(x, 1.1, 0.005, units=np.full(x.size, 2.0))
    assert doubled.depth >= plain_choice.depth
    err = np.abs(polys.relu_by_comparator(x, 1.1, doubled.stages) - np.maximum(x, 0)) * 2
    assert doubled.mae == pytest.approx(float(err.mean())) and doubled.mae <= 0.005


def test_export_with_equalisation_matches_torch_and_reports_channel_scales():
    net = _net(4)
    rng = np.random.default_rng(4)
    calib = rng.random((64, 1, 12, 16))
    program, report = export_layers(leaf_layers(net), (1, 12, 16), calib, relu_equalize=True)
    x = rng.random((1, 12, 16))
    want = net(torch.as_tensor(x[None], dtype=torch.float32))[0].detach().numpy()
    np.testing.assert_allclose(plain.run_exact(program, x), want, atol=1e-4)
    np.testing.assert_allclose(plain.run(program, x).output, want, atol=0.05)
    relus = [r for r in report.layers if r["replaces"] == "relu"]
    assert [("channel_scales" in r) for r in relus] == [True, True, False]
