"""The model file format: one torch file per network, refused clearly when wrong or old.

A model file is `torch.save` of a dict:

| key | value |
|---|---|
| `format` | `"ciphernav-model"` |
| `version` | `FORMAT_VERSION` (int); an older or newer file is refused |
| `kind` | one of `KINDS`: teacher-export, student1, student2, fhe_student, action_head |
| `arch` | the constructor arguments of the network (JSON-like dict) |
| `state_dict` | the weights (float32, or float16 when saved with `half=True`) |
| `dtype` | `"float32"` or `"float16"`: how the weights are stored (loaded as float32) |
| `fingerprint` | sha256 of the stored weights (first 16 hex digits) |
| `meta` | free metadata: what it was distilled from, figures, the model an action head is for |

`load_model(path, kind=None)` returns `(network in eval mode, info)` where `info` holds kind,
arch, dtype, fingerprint and meta. Loading uses `weights_only=True` (no code in the file).
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ciphernav.models.action_head import ActionHead
from ciphernav.models.fhe_student import FHEStudent
from ciphernav.models.student import ConvPolicyNet

FORMAT = "ciphernav-model"
FORMAT_VERSION = 1
KINDS = ("teacher-export", "student1", "student2", "fhe_student", "action_head")


class ModelFileError(ValueError):
    """A model file that is missing, foreign, of another format version or of the wrong kind."""


def build(kind: str, arch: dict[str, Any]) -> nn.Module:
    """A fresh network of `kind` from its constructor arguments."""
    if kind in ("teacher-export", "student1", "student2"):
        return ConvPolicyNet(**arch)
    if kind == "action_head":
        return ActionHead(**arch)
    if kind == "fhe_student":
        return FHEStudent(**arch)
    raise ModelFileError(f"unknown model kind {kind!r}: this ciphernav knows {', '.join(KINDS)}")


def fingerprint(state_dict: dict[str, torch.Tensor]) -> str:
    """sha256 (16 hex digits) over the names, shapes, dtypes and bytes of the weights."""
    h = hashlib.sha256()
    for name in sorted(state_dict):
        t = state_dict[name].detach().cpu().contiguous().reshape(-1)
        h.update(f"{name}:{tuple(t.shape)}:{t.dtype}".encode())
        h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()[:16]


def stored_state(net: nn.Module, half: bool = False) -> dict[str, torch.Tensor]:
    sd = {k: v.detach().cpu().clone() for k, v in net.state_dict().items()}
    if half:
        sd = {k: v.half() if v.is_floating_point() and not torch.isinf(v).any() else v
              for k, v in sd.items()}
    return sd


def save_model(
    path: str | Path, net: nn.Module, kind: str, meta: dict[str, Any] | None = None,
    half: bool = False,
) -> dict[str, Any]:
    """Write `net` (which must carry its constructor args as `net.arch`) as a model file."""
    if kind not in KINDS:
        raise ModelFileError(f"unknown model kind {kind!r}: choose one of {', '.join(KINDS)}")
    arch = getattr(net, "arch", None)
    if not isinstance(arch, dict):
        raise ModelFileError(f"{type(net).__name__} has no `arch` dict of constructor arguments")
    sd = stored_state(net, half)
    payload = {
        "format": FORMAT, "version": FORMAT_VERSION, "kind": kind, "arch": arch,
        "state_dict": sd, "dtype": "float16" if half else "float32",
        "fingerprint": fingerprint(sd), "meta": dict(meta or {}),
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
    return {k: v for k, v in payload.items() if k != "state_dict"}


def read_header(path: str | Path) -> dict[str, Any]:
    """The checked file contents (format, version, kind present and valid), weights included."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"no model file at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # foreign pickle, zip of another kind, damaged file
        raise ModelFileError(
            f"{path} is not a ciphernav model file (torch could not read it: "
            f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''})"
        ) from exc
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise ModelFileError(
            f"{path} is a torch file but not a ciphernav model file (no format '{FORMAT}')")
    version = payload.get("version")
    if version != FORMAT_VERSION:
        raise ModelFileError(
            f"{path} has model format version {version}, this ciphernav reads version "
            f"{FORMAT_VERSION}: regenerate it with `ciphernav distill`")
    kind = payload.get("kind")
    if kind not in KINDS:
        raise ModelFileError(f"{path} holds unknown model kind {kind!r} "
                             f"(known: {', '.join(KINDS)})")
    for key in ("arch", "state_dict"):
        if not isinstance(payload.get(key), dict):
            raise ModelFileError(f"{path} has no '{key}' dict")
    return payload


def load_model(
    path: str | Path, kind: str | Iterable[str] | None = None
) -> tuple[nn.Module, dict[str, Any]]:
    """The network stored at `path` in eval mode (float32) and its info (kind, arch, meta, ...).

    `kind`, when given (one kind or several), is the kind expected; another is refused.
    """
    payload = read_header(path)
    if kind is not None:
        wanted = (kind,) if isinstance(kind, str) else tuple(kind)
        if payload["kind"] not in wanted:
            raise ModelFileError(
                f"{path} holds a {payload['kind']} model, expected {' or '.join(wanted)}")
    try:
        net = build(payload["kind"], payload["arch"])
    except ModelFileError:
        raise
    except Exception as exc:
        raise ModelFileError(f"{path}: its architecture {payload['arch']} cannot be built for "
                             f"kind {payload['kind']}: {exc}") from exc
    sd = {k: v.float() if v.is_floating_point() else v for k, v in payload["state_dict"].items()}
    try:
        net.load_state_dict(sd, strict=True)
    except RuntimeError as exc:
        raise ModelFileError(f"{path}: weights do not match its stated architecture "
                             f"{payload['arch']}: {str(exc).splitlines()[0]}") from exc
    net.eval()
    info = {k: payload.get(k) for k in ("kind", "arch", "dtype", "fingerprint", "version")}
    info["meta"] = payload.get("meta", {})
    info["path"] = str(path)
    return net, info
