"""Any model file -> the torch network the encrypted server will compute, in eval mode.

A teacher zip becomes its plain-torch actor (extractor, trunk, action mean layer); a ciphernav
model file is loaded as saved. The action head (`<stem>_head.pt` beside the file, or a path)
is returned when one exists for that very model, as `rl.policies` flies it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import nn

from ciphernav.models.files import ModelFileError, fingerprint, load_model
from ciphernav.models.student import teacher_export
from ciphernav.rl.policies import head_path_for
from ciphernav.rl.policy import load_teacher, teacher_parts


def load_network(
    path: str | Path, head: str | Path | None | bool = True
) -> tuple[nn.Module, nn.Module | None, dict[str, Any]]:
    """(network, action head or None, info with at least `kind` and `fingerprint`)."""
    path = Path(path)
    if path.suffix == ".zip":
        net: nn.Module = teacher_export(*teacher_parts(load_teacher(path)))
        info: dict[str, Any] = {"kind": "teacher-export", "arch": net.arch,
                                "fingerprint": fingerprint(net.state_dict()), "meta": {}}
    else:
        net, info = load_model(path)
    if info["kind"] == "action_head":
        raise ModelFileError(f"{path} is an action head, not a network over frames")
    head_net = None
    if info["kind"] != "fhe_student" and head is not None and head is not False:
        hp = head_path_for(path) if head is True else Path(head)
        if hp.is_file() or head is not True:
            head_net, hinfo = load_model(hp, kind="action_head")
            if hinfo["meta"].get("for_fingerprint") != info["fingerprint"]:
                raise ModelFileError(f"{hp} is the action head of another model than {path}")
    return net.eval(), head_net, info
