"""Any model file -> a batch policy for closed-loop flight.

- a teacher zip written by `ciphernav train`: the library's deterministic action;
- a ciphernav model file (`ciphernav.models.files`): teacher-export, student1 or student2 fly
  with their action head (the paper's 3-layer network) when one sits beside them as
  `<stem>_head.pt` and was trained for that very model (its fingerprint), else with the library's
  post-processing clip(action_net(latent), -1, 1); an fhe_student computes its action itself;
  an action head alone is refused (it needs a latent, not a frame).

Actions are clipped to the bounds [-1, 1] on the client, as the environment does.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from ciphernav.models.files import ModelFileError, load_model
from ciphernav.models.student import ConvPolicyNet
from ciphernav.rl.policy import load_teacher
from ciphernav.rl.train import teacher_batch_policy
from ciphernav.sim.evaluation import BatchPolicy


def head_path_for(path: str | Path) -> Path:
    """Where the action head of the model file `path` is looked for: `<stem>_head.pt`."""
    path = Path(path)
    return path.with_name(f"{path.stem}_head.pt")


def model_batch_policy(net: nn.Module, head: nn.Module | None = None) -> BatchPolicy:
    """uint8 frames (B, 1, 50, 150) -> actions (B, 2) in [-1, 1] from a torch network.

    With `head`, the action is head(net.latent(x)); without, `net(x)` (for the students the
    library's clip(action_net(latent)); for the FHE-aware student its own output).
    """
    if head is not None and not isinstance(net, ConvPolicyNet):
        raise TypeError(f"an action head acts on a ConvPolicyNet's latent; a "
                        f"{type(net).__name__} computes its action itself")
    net.eval()
    if head is not None:
        head.eval()

    @torch.no_grad()
    def act(obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(np.asarray(obs)).float() / 255.0
        y = head(net.latent(x)) if isinstance(net, ConvPolicyNet) and head is not None else net(x)
        return torch.clamp(y, -1.0, 1.0).numpy().astype(np.float32)

    return act


def load_model_policy(path: str | Path, head: str | Path | None | bool = True
                      ) -> tuple[BatchPolicy, dict[str, Any]]:
    """A batch policy from a ciphernav model file, and what it flies with.

    `head=True` looks for `<stem>_head.pt` beside the file, `False`/`None` uses none, a path
    uses that head file (refused if it was trained for another model).
    """
    net, info = load_model(path)
    if info["kind"] == "action_head":
        raise ModelFileError(f"{path} is an action head: evaluate the model it belongs to, "
                             f"with the head beside it as <model>_head.pt")
    head_net, used = None, "library clip(action_net(latent), -1, 1)"
    if info["kind"] == "fhe_student":
        used = "its own folded action head"
    elif head is not None and head is not False:
        hp = head_path_for(path) if head is True else Path(head)
        if hp.is_file() or head is not True:
            head_net, hinfo = load_model(hp, kind="action_head")
            target = hinfo["meta"].get("for_fingerprint")
            if target != info["fingerprint"]:
                raise ModelFileError(
                    f"{hp} was trained for the model with fingerprint {target}, but {path} "
                    f"has {info['fingerprint']}: it is another model's head")
            used = f"action head {hp.name}"
    return model_batch_policy(net, head_net), {**info, "action_from": used}


def load_batch_policy(path: str | Path) -> BatchPolicy:
    """The deterministic policy stored at `path`: a teacher zip or any ciphernav model file."""
    path = Path(path)
    if path.suffix == ".zip":
        return teacher_batch_policy(load_teacher(path))
    return load_model_policy(path)[0]
