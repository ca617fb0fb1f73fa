import numpy as np
import torch
from torch import nn

from ciphernav.export.fold import fold_batchnorm
from ciphernav.fhe.ops.conv2d import correlate


def _trained_bn(n: int, seed: int) -> nn.Module:
    g = torch.Generator().manual_seed(seed)
    bn = nn.BatchNorm1d(n) if seed % 2 else nn.BatchNorm2d(n)
    bn.running_mean.copy_(torch.randn(n, generator=g))
    bn.running_var.copy_(torch.rand(n, generator=g) + 0.5)
    bn.weight.data.copy_(torch.randn(n, generator=g))
    bn.bias.data.copy_(torch.randn(n, generator=g))
    return bn.eval()


def test_conv_batchnorm_folding_matches_torch():
    torch.manual_seed(0)
    conv, bn = nn.Conv2d(2, 4, 3, 2), _trained_bn(4, 2)
    x = torch.rand(1, 2, 9, 11)
    w, b = fold_batchnorm(conv, bn)
    got = correlate(x[0].double().numpy(), w, b, (2, 2), (0, 0))
    np.testing.assert_allclose(got, bn(conv(x))[0].detach().numpy(), atol=1e-5)


def test_linear_batchnorm_folding_matches_torch():
    torch.manual_seed(1)
    lin, bn = nn.Linear(7, 5), _trained_bn(5, 3)
    x = torch.randn(3, 7)
    w, b = fold_batchnorm(lin, bn)
    got = x.double().numpy() @ w.T + b
    np.testing.assert_allclose(got, bn(lin(x)).detach().numpy(), atol=1e-5)


def test_folding_without_batchnorm_keeps_the_layer():
    lin = nn.Linear(3, 2)
    w, b = fold_batchnorm(lin, None)
    np.testing.assert_array_equal(w, lin.weight.detach().double().numpy())
