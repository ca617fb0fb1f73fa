"""The distillation steps: Student1 from the teacher, Student2 from Student1, the action heads.

All loops draw minibatches with a seeded generator, use Adam with a cosine learning-rate decay
and show a progress bar; with `progress=False` (logs and tests) one line per epoch instead.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from torch import nn

from ciphernav.config import DistillConfig
from ciphernav.distill.data import Dataset
from ciphernav.distill.losses import cosine_loss, normalized_mse
from ciphernav.metrics import mae, r2
from ciphernav.models.action_head import ActionHead
from ciphernav.models.student import ConvPolicyNet, student1, student2

_log = Console(stderr=True)


def _bar(enabled: bool) -> Progress:
    return Progress(TextColumn("[bold]{task.description}[/]"), BarColumn(),
                    TextColumn("{task.completed}/{task.total}"), TextColumn("{task.fields[msg]}"),
                    TimeElapsedColumn(), TimeRemainingColumn(), disable=not enabled)


def fit(
    params: list[nn.Parameter], n: int, step: Callable[[np.ndarray], torch.Tensor],
    epochs: int, batch_size: int, lr: float, desc: str, seed: int = 0, progress: bool = True,
    weight_decay: float = 0.0,
) -> list[float]:
    """Minimise `step(batch_indices)` over `epochs` passes; returns the mean loss per epoch."""
    if n < 1:
        raise ValueError("no training samples")
    opt = torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)
    per_epoch = max(1, math.ceil(n / batch_size))
    total = per_epoch * epochs
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, total) / total)) * 0.97 + 0.03)
    rng = np.random.default_rng(seed)
    history: list[float] = []
    t0 = time.perf_counter()
    with _bar(progress) as bar:
        task = bar.add_task(desc, total=total, msg="")
        for epoch in range(epochs):
            perm = rng.permutation(n)
            losses = []
            for b in range(per_epoch):
                idx = np.sort(perm[b * batch_size:(b + 1) * batch_size])
                if idx.size < 2:
                    continue
                loss = step(idx)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                sched.step()
                losses.append(float(loss.detach()))
                bar.update(task, advance=1, msg=f"loss {np.mean(losses[-50:]):.4f}")
            history.append(float(np.mean(losses)) if losses else float("nan"))
            if not progress:  # a log has no live bar
                _log.print(f"{desc}: epoch {epoch + 1}/{epochs}, loss {history[-1]:.4f}, "
                           f"{time.perf_counter() - t0:.0f} s")
    return history


def images(ds: Dataset, idx: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(ds.obs[idx]).float() / 255.0


@torch.no_grad()
def latents(net: ConvPolicyNet, obs: np.ndarray, batch: int = 512) -> np.ndarray:
    net.eval()
    out = [net.latent(torch.as_tensor(obs[i:i + batch]).float() / 255.0).numpy()
           for i in range(0, len(obs), batch)]
    return np.concatenate(out) if out else np.zeros((0, net.latent_dim), np.float32)


@torch.no_grad()
def actions(net: nn.Module, obs: np.ndarray, head: nn.Module | None = None,
            batch: int = 512) -> np.ndarray:
    """Clipped actions of `net` (with `head` on its latent when given) on uint8 frames."""
    if head is not None and not isinstance(net, ConvPolicyNet):
        raise TypeError(f"an action head acts on a ConvPolicyNet's latent; a "
                        f"{type(net).__name__} computes its action itself")
    net.eval()
    out = []
    for i in range(0, len(obs), batch):
        x = torch.as_tensor(obs[i:i + batch]).float() / 255.0
        y = head(net.latent(x)) if isinstance(net, ConvPolicyNet) and head is not None else net(x)
        out.append(torch.clamp(y, -1, 1).numpy())
    return np.concatenate(out)


def action_figures(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, float]:
    return {"mae": mae(y_true, y_pred), "r2": r2(y_true, y_pred)}


@torch.no_grad()
def calibrate_feature_scale(net: ConvPolicyNet, ds: Dataset, batch: int = 512,
                            limit: int = 20_000) -> float:
    """Fold the least-squares scale s = <f_s, f_t> / <f_s, f_s> into the linear block's BN.

    Cosine similarity ignores the features' norm, but the trunk does not; ReLU(s y) = s ReLU(y)
    for s > 0, so scaling the BatchNorm's weight and bias by s rescales the features exactly.
    """
    net.eval()
    n = min(len(ds), limit)
    num = den = 0.0
    for i in range(0, n, batch):
        idx = np.arange(i, min(i + batch, n))
        fs = net.features(images(ds, idx))
        ft = torch.as_tensor(ds.features[idx]).float()
        num += float((fs * ft).sum())
        den += float((fs * fs).sum())
    s = num / den if den > 0 else 1.0
    if s > 0:
        bn = net.extractor.linear[1]
        assert isinstance(bn, nn.BatchNorm1d)  # the linear block: Linear, BatchNorm1d, ReLU
        bn.weight.mul_(s)
        bn.bias.mul_(s)
    return s


def train_student1(
    teacher: ConvPolicyNet, train: Dataset, cfg: DistillConfig, filters: int | None = None,
    epochs: int | None = None, progress: bool = True,
) -> tuple[ConvPolicyNet, dict[str, Any]]:
    """Student1: the feature extractor distilled with the cosine loss on the teacher's features;
    the teacher's trunk and action layer copied and frozen."""
    torch.manual_seed(cfg.seed)
    net = student1(teacher, filters or cfg.filters, cfg.kernel, cfg.stride)
    feats = torch.as_tensor(train.features)

    def step(idx: np.ndarray) -> torch.Tensor:
        net.extractor.train()
        return cosine_loss(net.features(images(train, idx)), feats[idx].float())

    hist = fit(list(net.extractor.parameters()), len(train), step, epochs or cfg.student1_epochs,
               cfg.batch_size, cfg.learning_rate, f"student1 F={filters or cfg.filters}",
               cfg.seed, progress, cfg.weight_decay)
    scale = calibrate_feature_scale(net, train)
    return net.eval(), {"loss_history": hist, "feature_scale": scale,
                        "loss": "1 - cos(student features, teacher features)"}


def train_student2(
    s1: ConvPolicyNet, train: Dataset, cfg: DistillConfig, features_dim: int, trunk_hidden: int,
    epochs: int | None = None, progress: bool = True, s1_latent: np.ndarray | None = None,
) -> tuple[ConvPolicyNet, dict[str, Any]]:
    """Student2 from Student1: cosine loss between the 64-d latents plus an action loss.

    The convolution block starts from Student1's, the action layer from Student1's (the
    teacher's). Loss: 1 - cos(latent2, latent1) + w * mean_j MSE_j(clip(action2), teacher
    action) / var_j, the action error of each component relative to its variance
    (`normalized_mse`).
    """
    torch.manual_seed(cfg.seed)
    (f, k, s), = [tuple(c) for c in s1.arch["convs"]]
    net = student2(f, k, s, features_dim, trunk_hidden, s1.latent_dim)
    net.extractor.cnn[0].load_state_dict(s1.extractor.cnn[0].state_dict())
    net.action_net.load_state_dict(s1.action_net.state_dict())
    z1 = torch.as_tensor(s1_latent if s1_latent is not None else latents(s1, train.obs))
    target_a = torch.as_tensor(train.action)
    var = target_a.var(dim=0).clamp_min(1e-6)
    w = cfg.student2_action_weight

    def step(idx: np.ndarray) -> torch.Tensor:
        net.train()
        z = net.latent(images(train, idx))
        a = torch.clamp(net.action_net(z), -1, 1)
        return cosine_loss(z, z1[idx]) + w * normalized_mse(a, target_a[idx], var)

    hist = fit([p for p in net.parameters() if p.requires_grad], len(train), step,
               epochs or cfg.student2_epochs, cfg.batch_size, cfg.learning_rate,
               f"student2 F={f} H={features_dim} T={trunk_hidden}", cfg.seed, progress,
               cfg.weight_decay)
    return net.eval(), {"loss_history": hist,
                        "loss": f"1 - cos(latent2, student1 latent) + {w} * mean_j "
                                "MSE_j(action2, teacher action) / var_j"}


def train_action_head(
    latent: np.ndarray, target: np.ndarray, cfg: DistillConfig, progress: bool = True,
    desc: str = "action head",
) -> tuple[ActionHead, dict[str, Any]]:
    """The 3-layer head from latent to the library's action; tanh pre-activations kept inside
    [-head_range, head_range] by a squared hinge penalty."""
    torch.manual_seed(cfg.seed)
    head = ActionHead(latent.shape[1], cfg.head_hidden, target.shape[1], "tanh")
    z, y = torch.as_tensor(latent).float(), torch.as_tensor(target).float()
    lim, w = cfg.head_range, cfg.head_range_weight

    def step(idx: np.ndarray) -> torch.Tensor:
        out, pre = head.preactivations(z[idx])
        pen = sum((torch.relu(p.abs() - lim) ** 2).mean() for p in pre)
        return ((out - y[idx]) ** 2).mean() + w * pen

    hist = fit(list(head.parameters()), len(z), step, cfg.head_epochs, 256, 3e-3, desc,
               cfg.seed, progress)
    return head.eval(), {"loss_history": hist, "activation": "tanh",
                         "range_penalty": f"{w} * mean(relu(|pre| - {lim})^2)"}


@torch.no_grad()
def head_figures(head: ActionHead, latent: np.ndarray, target: np.ndarray,
                 against: str = "library") -> dict[str, Any]:
    """How closely the head reproduces its target (the library's action, or the teacher's
    plan: `against` names it), with exact tanh and with the paper's polynomial."""
    z = torch.as_tensor(latent).float()
    out, pre = head.preactivations(z)
    poly = head.with_paper_tanh7()(z)
    allpre = torch.cat([p.flatten() for p in pre])
    return {
        f"vs_{against}": action_figures(target, torch.clamp(out, -1, 1).numpy()),
        f"vs_{against}_with_paper_tanh7": action_figures(target,
                                                         torch.clamp(poly, -1, 1).numpy()),
        "preactivation_fraction_outside_[-2,2]": float((allpre.abs() > 2).float().mean()),
        "preactivation_max_abs": float(allpre.abs().max()),
    }
