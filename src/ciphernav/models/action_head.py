"""The paper's replacement of the library's action post-processing ("OpenAI Gym Library").

The library turns the 64-d latent into an action as clip(action_net(latent), -1, 1) (the mean
of the Gaussian, clipped to the action bounds). The paper learns that map with a 3-layer
network trained in plaintext, whose weights are then used encrypted. `ActionHead` is that
network: Linear(64, h) -> act -> Linear(h, h) -> act -> Linear(h, 2).

The hidden activation is tanh by default: encrypted, tanh becomes the paper's degree-7
polynomial on [-2, 2] (`models.poly.TANH7_PAPER`), so training keeps the pre-activations inside
[-range, range] with a penalty (`preactivations` exposes them). `with_paper_tanh7()` returns a
copy whose tanh is replaced by that polynomial, to measure what the encrypted head computes.
ReLU is available for comparison only: encrypted it needs an expensive comparator.

Forward contract: latent (B, 64) -> action (B, 2), unclipped (the client clips after
decryption, as the environment does).
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from ciphernav.models.poly import paper_tanh7

ACTIVATIONS = ("tanh", "relu")


class ActionHead(nn.Module):
    def __init__(
        self, latent_dim: int = 64, hidden: int = 32, action_dim: int = 2,
        activation: str = "tanh",
    ) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}: choose {', '.join(ACTIVATIONS)}")
        self.arch = {"latent_dim": int(latent_dim), "hidden": int(hidden),
                     "action_dim": int(action_dim), "activation": activation}
        act = nn.Tanh if activation == "tanh" else nn.ReLU
        self.fc1 = nn.Linear(latent_dim, hidden)
        self.act1: nn.Module = act()
        self.fc2 = nn.Linear(hidden, hidden)
        self.act2: nn.Module = act()
        self.fc3 = nn.Linear(hidden, action_dim)

    def preactivations(self, latent: torch.Tensor) -> tuple[torch.Tensor, list[torch.Tensor]]:
        """The action and the inputs of both hidden activations."""
        p1 = self.fc1(latent)
        p2 = self.fc2(self.act1(p1))
        return self.fc3(self.act2(p2)), [p1, p2]

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        return self.fc3(self.act2(self.fc2(self.act1(self.fc1(latent)))))

    def with_paper_tanh7(self) -> ActionHead:
        """A copy whose tanh activations are the paper's degree-7 polynomial (what FHE runs)."""
        if self.arch["activation"] != "tanh":
            raise ValueError("only a tanh head has the paper's polynomial form")
        head = copy.deepcopy(self).eval()
        head.act1, head.act2 = paper_tanh7(), paper_tanh7()
        return head
