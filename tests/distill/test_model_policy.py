import numpy as np
import pytest
import torch

from ciphernav.models.action_head import ActionHead
from ciphernav.models.files import ModelFileError, save_model
from ciphernav.models.student import student2
from ciphernav.rl.policies import head_path_for, load_batch_policy, load_model_policy


@pytest.fixture()
def student_file(tmp_path):
    torch.manual_seed(0)
    net = student2(filters=8, features_dim=16, trunk_hidden=8).eval()
    info = save_model(tmp_path / "student2.pt", net, "student2")
    return tmp_path / "student2.pt", net, info


def test_a_student_file_flies_with_the_head_beside_it(student_file):
    path, net, info = student_file
    head = ActionHead(64, 8, 2).eval()
    save_model(head_path_for(path), head, "action_head", {"for_fingerprint": info["fingerprint"]})
    act, got = load_model_policy(path)
    assert got["action_from"] == "action head student2_head.pt"
    obs = np.random.default_rng(0).integers(0, 256, (3, 1, 50, 150), dtype=np.uint8)
    with torch.no_grad():
        want = head(net.latent(torch.as_tensor(obs).float() / 255)).clamp(-1, 1).numpy()
    assert np.allclose(act(obs), want, atol=1e-6)
    assert load_batch_policy(path)(obs).shape == (3, 2)


def test_without_a_head_the_library_action_is_used(student_file):
    path, net, _ = student_file
    act, got = load_model_policy(path)
    assert got["action_from"].startswith("library")
    obs = np.zeros((2, 1, 50, 150), np.uint8)
    with torch.no_grad():
        assert np.allclose(act(obs), net(torch.zeros(2, 1, 50, 150)).numpy(), atol=1e-6)


def test_a_head_trained_for_another_model_is_refused(student_file):
    path, _, _ = student_file
    save_model(head_path_for(path), ActionHead(), "action_head", {"for_fingerprint": "0" * 16})
    with pytest.raises(ModelFileError, match="another model's head"):
        load_model_policy(path)


def test_an_action_head_alone_cannot_fly(tmp_path):
    save_model(tmp_path / "h.pt", ActionHead(), "action_head")
    with pytest.raises(ModelFileError, match="is an action head"):
        load_batch_policy(tmp_path / "h.pt")
