"""Training of the FHE-aware student (`models.fhe_student.FHEStudent`) from the teacher.

Loss: 1 - cos(P latent, teacher latent) + w_a * mean_j MSE_j(clip(action), teacher action) / var_j
+ w_r * (sum over the polynomial activations of the mean squared distance of their inputs
outside their intervals) + w_r * mean(relu(|action| - 2)^2). The polynomials' coefficients are
trained with the weights. P is the identity where the student has fc2 (its latent is the odd
cubic's output, signed as the teacher's tanh latent); without fc2 the latent is a quadratic's
output, mostly of one sign, so P is a linear probe trained beside the network and dropped
after training (it is not part of the network or its file). After training a calibration pass
in eval mode records each activation's observed input range and the fraction of inputs outside
its interval (held-out).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ciphernav.config import DistillConfig
from ciphernav.distill.data import Dataset
from ciphernav.distill.losses import cosine_loss, normalized_mse
from ciphernav.distill.train import action_figures, actions, fit, images
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.files import load_model, save_model
from ciphernav.models.poly import poly_modules, range_penalty
from ciphernav.models.student import ConvPolicyNet
from ciphernav.sim.latency import COMMAND_SIZE


def initial_student(cfg: DistillConfig, outputs: int) -> FHEStudent:
    """A fresh FHE-aware student with `outputs` values (2 per plan command), or the one at
    `cfg.fhe_init` with its head grown to `outputs`: every plan step starts as its action
    (a plan that holds the current command), every other layer as trained."""
    if not cfg.fhe_init:
        return FHEStudent(cfg.fhe_filters, cfg.fhe_kernel, cfg.fhe_stride, cfg.fhe_hidden,
                          action_dim=outputs, fc2=cfg.fhe_fc2)
    base, info = load_model(cfg.fhe_init, kind="fhe_student")
    assert isinstance(base, FHEStudent)
    old = base.head.out_features
    if outputs % old:
        raise ValueError(f"{cfg.fhe_init} answers {old} values: a plan of {outputs} values "
                         f"cannot start from it")
    net = FHEStudent(**{k: v for k, v in info["arch"].items() if k != "action_dim"},
                     action_dim=outputs)
    state = {k: v for k, v in base.state_dict().items() if not k.startswith("head.")}
    net.load_state_dict(state, strict=False)
    with torch.no_grad():
        net.head.weight.copy_(base.head.weight.repeat(outputs // old, 1))
        net.head.bias.copy_(base.head.bias.repeat(outputs // old))
    return net


def train_fhe_student(
    train: Dataset, cfg: DistillConfig, progress: bool = True, epochs: int | None = None,
) -> tuple[FHEStudent, dict[str, Any]]:
    torch.manual_seed(cfg.seed)
    net = initial_student(cfg, int(train.action.shape[1]))
    z_t = torch.as_tensor(train.latent)
    probe = None if net.arch["fc2"] else nn.Linear(net.latent_dim, z_t.shape[1])
    params = list(net.parameters()) + (list(probe.parameters()) if probe is not None else [])
    a_t = torch.as_tensor(train.action)
    var = a_t.var(dim=0).clamp_min(1e-6)
    wa, wr = cfg.fhe_action_weight, cfg.fhe_range_weight
    steps = plan_step_weights(cfg, int(a_t.shape[1]))
    w_steps = None if cfg.fhe_plan_focus == 0 else torch.as_tensor(steps, dtype=a_t.dtype)

    def step(idx: np.ndarray) -> torch.Tensor:
        net.train()
        z = net.latent(images(train, idx))
        a = net.head(z)
        zp = z if probe is None else probe(z)
        loss = cosine_loss(zp, z_t[idx]) + wa * normalized_mse(torch.clamp(a, -1, 1), a_t[idx],
                                                                var, w_steps)
        return loss + wr * (range_penalty(net) + (torch.relu(a.abs() - 2.0) ** 2).mean())

    hist = fit(params, len(train), step, epochs or cfg.fhe_epochs,
               cfg.batch_size, cfg.learning_rate, "fhe student", cfg.seed, progress,
               cfg.weight_decay)
    mean = "mean_j" if w_steps is None else \
        f"(mean_j weighted {cfg.fhe_plan_tail_weight:g} past plan step {cfg.fhe_plan_focus})"
    return net.eval(), {"loss_history": hist,
                        "plan_step_weights": steps.tolist(),
                        "loss": f"1 - cos({'latent' if probe is None else 'P latent'}, "
                                f"teacher latent) + {wa} * {mean} "
                                f"MSE_j(clip(action), teacher action) / var_j + {wr} * range "
                                "penalties"}


def plan_step_weights(cfg: DistillConfig, outputs: int) -> np.ndarray:
    """The action loss's weight of each of `outputs` values (`COMMAND_SIZE` per plan command,
    command by command): 1 for the first `cfg.fhe_plan_focus` commands (all of them at 0),
    `cfg.fhe_plan_tail_weight` for the rest."""
    step = np.arange(outputs) // COMMAND_SIZE
    return np.where(step < (cfg.fhe_plan_focus or outputs), 1.0, cfg.fhe_plan_tail_weight)


@torch.no_grad()
def calibrate_ranges(net: FHEStudent, obs: np.ndarray, batch: int = 512) -> dict[str, Any]:
    """Eval-mode pass over `obs`: each activation's observed range and share outside."""
    net.eval()
    mods = poly_modules(net)
    for _, m in mods:
        m.reset_counts(observed=True)
        m.track = True
    try:
        for i in range(0, len(obs), batch):
            net(torch.as_tensor(obs[i:i + batch]).float() / 255.0)
    finally:
        for _, m in mods:
            m.track = False
    return {n: m.spec() for n, m in mods}


def train_and_save_fhe_student(
    teacher: ConvPolicyNet, train: Dataset, hold: Dataset, path: Path, cfg: DistillConfig,
    progress: bool = True,
) -> dict[str, Any]:
    net, hist = train_fhe_student(train, cfg, progress)
    ranges = calibrate_ranges(net, hold.obs)
    fig = action_figures(hold.action, actions(net, hold.obs))
    save_model(path, net, "fhe_student",
               {"from": "teacher.pt (features via its latent, and its actions)",
                "training": hist, "spec": net.spec(), "holdout_ranges": ranges,
                "holdout_vs_teacher": fig})
    return {"spec": net.spec(), "holdout_ranges": ranges, "training": hist,
            "holdout_vs_teacher": fig}
