"""The teacher as a Stable-Baselines3 policy: the paper's extractor and a shared tanh trunk.

SB3 >= 1.8 builds no shared layers from `net_arch`, so the trunk comes in through
`_build_mlp_extractor`. BatchNorm follows SB3's `set_training_mode`: batch statistics while PPO
updates, running statistics while collecting rollouts, evaluating and exporting; unless
`norm_frozen` (`PPOConfig.freeze_norm`), when it keeps its running statistics in the updates too,
so that fine-tuning in another world changes the policy through its weights only; and unless
`critic_detached` (`PPOConfig.detach_critic`), when the value loss trains the value head alone and
the extractor and trunk learn from the actor's loss only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.vec_env import VecEnv
from torch import nn

from ciphernav.models.teacher import (
    FEATURES_DIM,
    LATENT_DIM,
    TEACHER_CONVS,
    ConvFeatureExtractor,
    SharedTrunk,
)


class PaperExtractor(BaseFeaturesExtractor):
    """SB3 features extractor around `ConvFeatureExtractor` (SB3 already scales uint8 by 1/255)."""

    def __init__(
        self,
        observation_space: gym.spaces.Box,
        convs: tuple[tuple[int, int, int], ...] = TEACHER_CONVS,
        features_dim: int = FEATURES_DIM,
    ) -> None:
        super().__init__(observation_space, features_dim)
        self.net = ConvFeatureExtractor(convs, features_dim, observation_space.shape)

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.net(observations)


class SharedTrunkExtractor(nn.Module):
    """The `mlp_extractor` SB3 expects, with one trunk feeding both actor and critic."""

    #: the critic sees the trunk's output without its gradient (the value loss stops at it)
    critic_detached: bool = False

    def __init__(self, features_dim: int, hidden: int = LATENT_DIM) -> None:
        super().__init__()
        self.trunk = SharedTrunk(features_dim, hidden)
        self.latent_dim_pi = hidden
        self.latent_dim_vf = hidden

    def _for_critic(self, z: torch.Tensor) -> torch.Tensor:
        return z.detach() if self.critic_detached else z

    def forward(self, features: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.trunk(features)
        return z, self._for_critic(z)

    def forward_actor(self, features: torch.Tensor) -> torch.Tensor:
        return self.trunk(features)

    def forward_critic(self, features: torch.Tensor) -> torch.Tensor:
        return self._for_critic(self.trunk(features))


class TeacherPolicy(ActorCriticPolicy):
    """Actor-critic with the paper's extractor, shared trunk, action and value heads."""

    #: BatchNorm stays in eval mode while PPO updates (running statistics fixed and used)
    norm_frozen: bool = False

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("features_extractor_class", PaperExtractor)
        kwargs.setdefault("share_features_extractor", True)
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        # SB3 annotates mlp_extractor as its MlpExtractor but only calls forward_actor,
        # forward_critic and reads latent_dim_pi/vf, which SharedTrunkExtractor provides
        self.mlp_extractor = SharedTrunkExtractor(self.features_dim)  # type: ignore[assignment]

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        if self.norm_frozen:
            for module in self.modules():
                if isinstance(module, (nn.BatchNorm1d, nn.BatchNorm2d)):
                    module.eval()


class NotATeacherError(ValueError):
    """The file is not a ciphernav teacher policy."""


def load_teacher(path: str | Path, device: str = "cpu", env: VecEnv | None = None,
                 hyper: dict[str, Any] | None = None) -> PPO:
    """Load a teacher saved by `ciphernav train`; anything else is refused with a clear error.

    With `env`, the teacher can go on training there, with PPO's saved hyperparameters replaced
    by `hyper` (SB3 attribute names: learning_rate, n_steps, ent_coef, ...)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no policy file at {path}")
    custom: dict[str, Any] = {"policy_class": TeacherPolicy, **(hyper or {})}
    try:
        model = PPO.load(path, env=env, device=device, custom_objects=custom)
    except Exception as exc:  # SB3 raises many kinds on a foreign or damaged zip
        raise NotATeacherError(
            f"{path} is not a ciphernav teacher (a Stable-Baselines3 PPO zip written by "
            f"`ciphernav train`): {type(exc).__name__}: {exc}"
        ) from exc
    if not isinstance(model.policy, TeacherPolicy):
        raise NotATeacherError(f"{path} holds a {type(model.policy).__name__}, not a TeacherPolicy")
    model.policy.set_training_mode(False)
    return model


def teacher_parts(model: PPO) -> tuple[ConvFeatureExtractor, SharedTrunk, nn.Linear]:
    """The torch modules of a loaded teacher: extractor, shared trunk and the action mean layer."""
    policy = model.policy
    extractor, trunk = policy.features_extractor, policy.mlp_extractor
    if not (isinstance(policy, TeacherPolicy) and isinstance(extractor, PaperExtractor)
            and isinstance(trunk, SharedTrunkExtractor)
            and isinstance(policy.action_net, nn.Linear)):
        raise NotATeacherError(f"a {type(policy).__name__} with a {type(extractor).__name__} "
                               f"is not a ciphernav teacher policy")
    return extractor.net, trunk.trunk, policy.action_net
