"""The Program bundle: a Program folder's two files (`program.json`, `weights.npz`) as one
PROGRAM envelope. The server advertises its SHA-256 as the model's digest; the drone checks it
before it reads a byte of the Program."""

from __future__ import annotations

import tempfile
from pathlib import Path

from ciphernav.fhe import program as fprogram
from ciphernav.serve.wire.envelope import Kind, open_, seal


class BundleError(ValueError):
    """A PROGRAM envelope that does not hold a Program's two files."""


def program_bundle(folder: Path) -> bytes:
    """A Program folder's two files as one PROGRAM envelope."""
    return seal(Kind.PROGRAM, [(folder / "program.json").read_bytes(),
                               (folder / "weights.npz").read_bytes()])


def program_from_bundle(bundle: bytes) -> fprogram.Program:
    """The drone's side of `program_bundle`: the Program the server advertised."""
    parts = open_(bundle, Kind.PROGRAM, max_parts=2).parts
    if len(parts) != 2:
        raise BundleError(f"a Program bundle has 2 parts, got {len(parts)}")
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "program.json").write_bytes(parts[0])
        (Path(tmp) / "weights.npz").write_bytes(parts[1])
        return fprogram.load(tmp)
