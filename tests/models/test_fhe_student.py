import pytest
import torch

from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.poly import PolyActivation


def test_fhe_student_shapes_fill_one_8192_slot_ciphertext():
    net = FHEStudent().eval()
    assert net.n_flatten == 20 * 11 * 36 == 7920 <= 8192
    x = torch.rand(3, 1, 50, 150)
    assert net(x).shape == (3, 2)
    assert net.latent(x).shape == (3, 64)


def test_fhe_student_depth_is_eight_with_batchnorm_folded():
    net = FHEStudent()
    assert net.depth() == 8
    assert net.spec()["layers"] == ["conv", "bn1", "act1", "flatten", "fc1", "bn2", "act2",
                                    "fc2", "act3", "head"]


def test_fhe_student_has_only_plain_layers_and_polynomials():
    net = FHEStudent()
    allowed = (torch.nn.Conv2d, torch.nn.BatchNorm2d, torch.nn.BatchNorm1d, torch.nn.Linear,
               torch.nn.Flatten, PolyActivation)
    for _, m in net.layers():
        assert isinstance(m, allowed)
    spec = net.spec()["activations"]
    assert spec["act1"]["degree"] == 2 and spec["act1"]["interval"] == [-4.0, 4.0]
    assert spec["act3"]["odd"] and spec["act3"]["interval"] == [-2.0, 2.0]
    assert "act1.coeffs" in net.state_dict() and "act1.interval" in net.state_dict()


def test_too_many_filters_for_the_slots_are_refused():
    with pytest.raises(ValueError, match="does not fit 8192 slots"):
        FHEStudent(filters=32)


def test_fhe_student_without_fc2_is_depth_five_and_its_latent_is_act2():
    net = FHEStudent(filters=16, kernel=6, stride=4, hidden=64, fc2=False).eval()
    assert net.n_flatten == 16 * 12 * 37 == 7104
    assert net.depth() == 5
    assert net.spec()["layers"] == ["conv", "bn1", "act1", "flatten", "fc1", "bn2", "act2",
                                    "head"]
    assert not hasattr(net, "fc2") and not hasattr(net, "act3")
    x = torch.rand(3, 1, 50, 150)
    with torch.no_grad():
        z = net.act2(net.bn2(net.fc1(net.flatten(net.act1(net.bn1(net.conv(x)))))))
        torch.testing.assert_close(net.latent(x), z)
    assert net(x).shape == (3, 2)


def test_fhe_student_without_fc2_needs_hidden_equal_to_latent():
    with pytest.raises(ValueError, match="hidden .32. must equal latent .64."):
        FHEStudent(hidden=32, latent=64, fc2=False)


def test_fhe_student_without_fc2_takes_its_latent_from_hidden():
    torch.manual_seed(0)
    net = FHEStudent(filters=8, kernel=6, stride=4, hidden=32, fc2=False).eval()
    assert net.latent_dim == 32 and net.arch["latent"] == 32
    assert net.latent(torch.rand(2, 1, 50, 150)).shape == (2, 32)
    assert FHEStudent().latent_dim == 64
