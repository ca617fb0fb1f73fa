import numpy as np
import pytest
import torch

from ciphernav.distill.losses import cosine_loss, normalized_mse
from ciphernav.metrics import mae, r2
from ciphernav.models.size import count_macs, count_params
from ciphernav.models.student import ConvPolicyNet, student1


def test_cosine_loss_on_known_vectors():
    a = torch.tensor([[1.0, 0.0], [1.0, 1.0], [1.0, 0.0]])
    b = torch.tensor([[2.0, 0.0], [-1.0, -1.0], [0.0, 3.0]])
    # aligned: 0, opposite: 2, orthogonal: 1 -> mean 1
    assert float(cosine_loss(a, b)) == pytest.approx(1.0)
    assert float(cosine_loss(a[:1], b[:1])) == pytest.approx(0.0)


def test_mae_against_hand_computed_values():
    y = np.array([[1.0, 0.0], [2.0, 1.0], [3.0, 2.0]])
    p = np.array([[1.5, 0.0], [2.0, 0.0], [2.5, 2.0]])
    assert mae(y, p) == pytest.approx((0.5 + 0 + 0 + 1 + 0.5 + 0) / 6)


def test_normalized_mse_is_the_mean_of_one_minus_r2_per_column():
    rng = np.random.default_rng(3)
    y = rng.normal(0, [0.2, 0.05], (400, 2))
    p = y + rng.normal(0, [0.02, 0.02], (400, 2))
    var = torch.as_tensor(y.var(axis=0))
    got = float(normalized_mse(torch.as_tensor(p), torch.as_tensor(y), var))
    assert got == pytest.approx(1 - r2(y, p), rel=1e-9)
    # the same absolute error weighs 16x more on the column with a quarter of the spread
    cols = [float(normalized_mse(torch.as_tensor(p[:, [i]]), torch.as_tensor(y[:, [i]]),
                                 var[[i]])) for i in range(2)]
    assert cols[1] > 10 * cols[0]


def test_mae_of_arrays_whose_shapes_differ_is_refused():
    with pytest.raises(ValueError, match="shapes differ"):
        mae(np.array([[1.0], [1.0]]), np.zeros(3))


def test_multiply_accumulates_of_student1():
    torch.manual_seed(0)
    s1 = student1(ConvPolicyNet(), filters=32)
    macs = count_macs(s1, (1, 50, 150))
    assert macs["conv"] == 32 * 11 * 36 * 8 * 8
    assert macs["linear"] == 12672 * 512 + 512 * 64 + 64 * 64 + 64 * 2
    assert macs["total"] == macs["conv"] + macs["linear"]
    assert count_params(s1) == (8 * 8 * 32 + 32) + 2 * 32 + (12672 * 512 + 512) + 2 * 512 + (
        512 * 64 + 64) + (64 * 64 + 64) + (64 * 2 + 2)
