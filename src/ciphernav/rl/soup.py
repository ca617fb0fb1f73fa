"""A teacher as the weight average of teachers fine-tuned from one teacher: a uniform "model
soup" (Wortsman et al., ICML 2022, "Model soups: averaging weights of multiple fine-tuned
models improves accuracy without increasing inference time").

Fine-tunes of one network tend to stay in one basin of the loss, where the mean of their
weights is itself a good network, often better than each; PPO fine-tunes here swing by about
0.05 in success from one run to the next, and the mean of their weights averages that swing
out at the cost of one network. Every floating-point tensor of the policies' state dicts is
averaged (weights, biases, the log std, BatchNorm's running statistics); integer ones
(BatchNorm's batch counter) come from the first teacher, as do PPO's saved hyperparameters
and optimiser state. Teachers of different architectures or action spaces are refused.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import torch
from stable_baselines3 import PPO

from ciphernav.rl.policy import NotATeacherError, load_teacher


def average_teachers(paths: Sequence[str | Path]) -> PPO:
    """The first teacher of `paths` with every floating-point tensor of its policy replaced by
    the mean over all of them (at least two)."""
    if len(paths) < 2:
        raise ValueError(f"a soup needs at least two teachers, got {len(paths)}")
    models = [load_teacher(p) for p in paths]
    first = models[0]
    states = [m.policy.state_dict() for m in models]
    for path, model, state in zip(paths[1:], models[1:], states[1:]):
        if model.action_space != first.action_space or not _same_shapes(states[0], state):
            raise NotATeacherError(f"{path} is not the same network as {paths[0]}: a soup "
                                   "averages fine-tunes of one teacher")
    mean = {name: (torch.stack([s[name] for s in states]).mean(dim=0)
                   if value.is_floating_point() else value)
            for name, value in states[0].items()}
    first.policy.load_state_dict(mean)
    return first


def _same_shapes(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> bool:
    return a.keys() == b.keys() and all(a[k].shape == b[k].shape for k in a)
