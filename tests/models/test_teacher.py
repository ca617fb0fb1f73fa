import pytest
import torch

from ciphernav.models.teacher import ConvFeatureExtractor, SharedTrunk, conv_output_shape


def test_teacher_extractor_shapes_follow_the_paper():
    assert conv_output_shape((1, 50, 150), ((32, 8, 4), (64, 4, 2), (64, 3, 1))) == (64, 2, 15)
    net = ConvFeatureExtractor().eval()
    assert net(torch.rand(4, 1, 50, 150)).shape == (4, 512)


def test_teacher_parameter_count():
    net = ConvFeatureExtractor()
    convs = (8 * 8 * 32 + 32) + (4 * 4 * 32 * 64 + 64) + (3 * 3 * 64 * 64 + 64)
    bns = 2 * (32 + 64 + 64) + 2 * 512
    linear = 1920 * 512 + 512
    assert sum(p.numel() for p in net.parameters()) == convs + bns + linear
    trunk = SharedTrunk()
    assert sum(p.numel() for p in trunk.parameters()) == 512 * 64 + 64 + 64 * 64 + 64


def test_convolutions_that_do_not_fit_are_refused():
    with pytest.raises(ValueError, match="do not fit"):
        conv_output_shape((1, 10, 10), ((32, 8, 4), (64, 4, 2)))
