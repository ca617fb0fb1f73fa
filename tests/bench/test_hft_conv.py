"""bench.hft_conv: the paper's HFT first convolution beside the packed kernels."""

from __future__ import annotations

import numpy as np
import pytest

from ciphernav.bench.hft_conv import hft_first_conv
from ciphernav.fhe import program as P
from ciphernav.pipeline.errors import PipelineError


def test_hft_first_conv_figures_beside_the_packed_kernels(insecure_ckks):
    rng = np.random.default_rng(14)
    prog = P.Program((1, 8, 12), [P.conv2d("conv1", rng.normal(size=(2, 1, 4, 4)),
                                           rng.normal(size=2), 2), P.output()])
    fig = hft_first_conv(prog, rng.random((1, 1, 8, 12)),
                         {"layers": [{"name": "conv1", "seconds": 0.5, "mae_vs_plain": 1e-6}]},
                         insecure_ckks)
    assert fig["layer"] == "conv1" and fig["packed_seconds"] == 0.5
    assert fig["max_abs_vs_plain"] <= 1e-3 and "first conv2d layer only" in fig["scope"]


def test_hft_first_conv_refuses_a_program_not_starting_with_a_one_channel_conv():
    prog = P.Program((1, 2, 2), [P.flatten("f"), P.output()])
    with pytest.raises(PipelineError, match="starting with a 1-channel conv2d"):
        hft_first_conv(prog, np.zeros((1, 1, 2, 2)), {"layers": []})
