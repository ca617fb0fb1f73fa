import numpy as np
import pytest
import torch

from ciphernav.config import DistillConfig
from ciphernav.distill.fhe import plan_step_weights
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


def test_weighted_normalized_mse_is_the_weighted_mean_and_ignores_a_zero_weight_column():
    rng = np.random.default_rng(4)
    y = torch.as_tensor(rng.normal(0, 1, (200, 3)))
    p = y + torch.as_tensor(rng.normal(0, [0.1, 0.3, 5.0], (200, 3)))
    var = y.var(dim=0)
    per = [float(normalized_mse(p[:, [i]], y[:, [i]], var[[i]])) for i in range(3)]
    w = torch.tensor([1.0, 3.0, 0.0])
    got = float(normalized_mse(p, y, var, w))
    assert got == pytest.approx((per[0] + 3 * per[1]) / 4, rel=1e-9)
    assert float(normalized_mse(p, y, var, torch.ones(3))) == pytest.approx(np.mean(per))


def test_plan_step_weights_fit_the_focused_commands_fully_and_the_tail_less():
    w = plan_step_weights(DistillConfig(fhe_plan=5, fhe_plan_focus=2,
                                        fhe_plan_tail_weight=0.25), 10)
    assert w.tolist() == [1, 1, 1, 1, 0.25, 0.25, 0.25, 0.25, 0.25, 0.25]
    assert plan_step_weights(DistillConfig(fhe_plan=5), 10).tolist() == [1.0] * 10


@pytest.mark.parametrize("kw, match", [
    ({"fhe_plan": 5, "fhe_plan_focus": 6}, "past the plan's 5 commands"),
    ({"fhe_plan_focus": -1}, "fhe_plan_focus must be >= 0"),
    ({"fhe_plan_tail_weight": 1.5}, r"fhe_plan_tail_weight must be in \[0, 1\]"),
])
def test_a_plan_focus_past_the_plan_or_a_tail_weight_out_of_range_is_refused(kw, match):
    with pytest.raises(ValueError, match=match):
        DistillConfig(**kw)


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
