"""Rotation keys on disk, one file per linear layer, in memory only while that layer runs.

Where a Program's whole rotation-key set would not fit in memory (the teacher at ring 2^17:
69 keys, 27 GB at the smallest key-switching setting), the client generates each linear layer's
rotation keys, writes them to that layer's file and drops them before the next layer
(`write_layer_keys`); the evaluator loads a layer's file just before the layer and drops it
after (`LayerKeys.before_step`). Peak key memory is then the relinearisation key plus the largest
layer's set; a key two layers share is written into both files. Not for bootstrapped plans:
their bootstrapping keys live in the same OpenFHE map and would be dropped too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from ciphernav.fhe import backend
from ciphernav.fhe.compile import Plan, Step


@dataclass
class LayerKeys:
    """The per-layer rotation-key files of one key pair: step index -> file, and their sizes."""

    cc: object
    files: dict[int, Path]
    sizes: dict[int, int]
    loaded: int | None = None
    load_seconds: float = 0.0

    @property
    def total_bytes(self) -> int:
        return sum(self.sizes.values())

    @property
    def largest_bytes(self) -> int:
        return max(self.sizes.values(), default=0)

    def before_step(self, index: int, step: Step) -> None:
        """Make exactly step `index`'s rotation keys resident (a `run(before_step=...)` hook)."""
        if step.kind != "linear" or index == self.loaded:
            return
        backend.clear_rotation_keys(self.cc)
        self.loaded = None
        if index in self.files:
            t0 = time.perf_counter()
            backend.load_rotation_keys(self.files[index])
            self.load_seconds += time.perf_counter() - t0
            self.loaded = index


def write_layer_keys(ctx: backend.Context, keys: backend.Keys, plan: Plan, folder: str | Path
                     ) -> LayerKeys:
    """Client: each linear step's rotation keys into `folder/step<k>.keys`, one layer in memory
    at a time. Leaves no rotation key resident."""
    if any(s.kind == "bootstrap" for s in plan.steps):
        raise ValueError("per-layer rotation keys are not supported for bootstrapped plans")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    files, sizes = {}, {}
    for k, step in enumerate(plan.steps):
        rotations = step.linear.rotations() if step.kind == "linear" else set()
        if not rotations:
            continue
        backend.clear_rotation_keys(ctx.cc)
        ctx.rotation_keygen(keys, rotations)
        files[k] = folder / f"step{k:03d}.keys"
        sizes[k] = backend.save_rotation_keys(keys, files[k])
    backend.clear_rotation_keys(ctx.cc)
    return LayerKeys(ctx.cc, files, sizes)
