import numpy as np
import pytest
import torch

from ciphernav.config import PPOConfig
from ciphernav.rl.policy import NotATeacherError, load_teacher
from ciphernav.rl.soup import average_teachers
from ciphernav.rl.train import make_model

SHIPPED = "src/ciphernav/assets/teacher.zip"


@pytest.fixture(scope="module")
def perturbed(tmp_path_factory):
    """The shipped teacher with every float weight shifted by +delta (saved) and -delta."""
    out = tmp_path_factory.mktemp("soup")
    paths = []
    for sign in (1.0, -1.0):
        model = load_teacher(SHIPPED)
        with torch.no_grad():
            for tensor in model.policy.state_dict().values():
                if tensor.is_floating_point():
                    tensor.add_(sign * 0.01)
        model.save(out / f"t{int(sign)}.zip")
        paths.append(out / f"t{int(sign)}.zip")
    return paths


def test_soup_of_opposite_shifts_is_the_original_teacher(perturbed):
    soup = average_teachers(perturbed).policy.state_dict()
    for name, value in load_teacher(SHIPPED).policy.state_dict().items():
        assert torch.allclose(soup[name].float(), value.float(), atol=1e-6), name


def test_soup_flies_as_the_mean_network_deterministically(perturbed):
    obs = np.random.default_rng(0).integers(0, 256, (4, 1, 50, 150), dtype=np.uint8)
    soup = average_teachers(perturbed).predict(obs, deterministic=True)[0]
    original = load_teacher(SHIPPED).predict(obs, deterministic=True)[0]
    assert np.allclose(soup, original, atol=1e-4)


def test_soup_of_one_teacher_is_refused():
    with pytest.raises(ValueError, match="at least two"):
        average_teachers([SHIPPED])


def test_soup_of_different_networks_is_refused(tmp_path):
    plan = make_model(PPOConfig(n_envs=1, n_steps=64, batch_size=64, plan=4))
    plan.save(tmp_path / "plan.zip")
    with pytest.raises(NotATeacherError, match="not the same network"):
        average_teachers([SHIPPED, tmp_path / "plan.zip"])
