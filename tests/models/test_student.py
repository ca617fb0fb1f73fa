import torch

from ciphernav.models.student import ConvPolicyNet, student1, student2, student_convs
from ciphernav.models.teacher import ConvFeatureExtractor, SharedTrunk


def _teacher() -> ConvPolicyNet:
    torch.manual_seed(0)
    return ConvPolicyNet().eval()


def test_student1_has_one_conv_block_and_the_teachers_feature_width():
    s1 = student1(_teacher(), filters=32).eval()
    assert s1.arch["convs"] == [[32, 8, 4]]
    assert s1.extractor.n_flatten == 32 * 11 * 36
    x = torch.rand(3, 1, 50, 150)
    assert s1.features(x).shape == (3, 512)
    assert s1.latent(x).shape == (3, 64)
    assert s1(x).shape == (3, 2)


def test_student1_copies_and_freezes_the_teachers_fully_connected_part():
    t = _teacher()
    s1 = student1(t, filters=16)
    for a, b in zip(t.trunk.parameters(), s1.trunk.parameters()):
        assert torch.equal(a, b) and not b.requires_grad
    assert torch.equal(t.action_net.weight, s1.action_net.weight)
    assert not s1.action_net.weight.requires_grad
    assert all(p.requires_grad for p in s1.extractor.parameters())


def test_student2_is_narrower_and_keeps_a_64_dim_latent():
    s2 = student2(filters=32, features_dim=128, trunk_hidden=32).eval()
    x = torch.rand(2, 1, 50, 150)
    assert s2.features(x).shape == (2, 128)
    assert s2.latent(x).shape == (2, 64)
    assert s2.arch["trunk_dims"] == [32, 64]


def test_forward_is_the_clipped_action_mean():
    s2 = student2(filters=8, features_dim=16, trunk_hidden=8).eval()
    with torch.no_grad():
        s2.action_net.weight.mul_(100.0)
        x = torch.rand(5, 1, 50, 150)
        raw = s2.action_net(s2.latent(x))
        assert torch.allclose(s2(x), raw.clamp(-1, 1))
        assert s2(x).abs().max() <= 1.0


def test_tanh_trunk_state_matches_the_teachers_shared_trunk():
    net = ConvPolicyNet()
    teacher_trunk = SharedTrunk()
    net.trunk.load_state_dict(teacher_trunk.state_dict())
    net.extractor.load_state_dict(ConvFeatureExtractor().state_dict())
    f = torch.randn(3, 512)
    assert torch.allclose(net.trunk(f), teacher_trunk(f))


def test_student_convs_refuses_nonpositive_sizes():
    import pytest

    with pytest.raises(ValueError, match=">= 1"):
        student_convs(0)
