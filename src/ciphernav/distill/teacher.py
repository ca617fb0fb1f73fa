"""The teacher as plain torch: its actor (extractor, trunk, action mean) out of the SB3 zip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ciphernav.models.files import load_model
from ciphernav.models.student import ConvPolicyNet, teacher_export
from ciphernav.rl.policy import load_teacher, teacher_parts


def load_teacher_net(path: str | Path, check: bool = True) -> ConvPolicyNet:
    """The teacher's actor from a teacher zip (or a teacher-export model file), in eval mode.

    With `check`, its action on random frames is compared with the library's deterministic
    action (they must agree to 1e-5).
    """
    path = Path(path)
    if path.suffix != ".zip":
        exported, _ = load_model(path, kind="teacher-export")
        if not isinstance(exported, ConvPolicyNet):
            raise TypeError(f"{path} holds a {type(exported).__name__}, not a ConvPolicyNet")
        return exported
    model = load_teacher(path)
    net = teacher_export(*teacher_parts(model))
    if check:
        obs = np.random.default_rng(0).integers(0, 256, (8, 1, 50, 150), dtype=np.uint8)
        lib = model.predict(obs, deterministic=True)[0]
        with torch.no_grad():
            ours = net(torch.as_tensor(obs).float() / 255.0).numpy()
        err = float(np.abs(lib - ours).max())
        if err > 1e-5:
            raise RuntimeError(f"teacher export differs from the library's action by {err}")
    return net
