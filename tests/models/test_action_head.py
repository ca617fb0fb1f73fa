import pytest
import torch

from ciphernav.models.action_head import ActionHead


def test_action_head_maps_latent_to_action_with_three_layers():
    head = ActionHead(64, 32, 2).eval()
    z = torch.rand(7, 64) * 2 - 1
    assert head(z).shape == (7, 2)
    linears = [m for m in head.modules() if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(64, 32), (32, 32), (32, 2)]


def test_preactivations_are_the_inputs_of_the_hidden_tanh():
    torch.manual_seed(0)
    head = ActionHead(64, 16, 2).eval()
    z = torch.randn(4, 64)
    out, (p1, p2) = head.preactivations(z)
    assert torch.allclose(out, head(z))
    assert torch.allclose(p1, head.fc1(z))
    assert torch.allclose(p2, head.fc2(torch.tanh(p1)))


def test_paper_tanh7_copy_stays_close_inside_the_interval():
    torch.manual_seed(0)
    head = ActionHead(64, 16, 2).eval()
    z = torch.rand(50, 64) * 0.2 - 0.1  # small latents keep pre-activations well inside [-2, 2]
    poly = head.with_paper_tanh7()
    assert torch.allclose(head(z), poly(z), atol=2e-2)
    assert isinstance(head.act1, torch.nn.Tanh)  # the original is untouched


def test_unknown_activation_is_refused():
    with pytest.raises(ValueError, match="unknown activation"):
        ActionHead(activation="gelu")
