"""Rotation keys on disk, one file per key, in memory only while a layer that uses them runs.

Where a Program's whole rotation-key set would not fit in memory (the teacher at ring 2^17:
31 keys of 400 MB at the smallest key-switching setting), the client generates each rotation
key alone and writes it to its own file (`write_layer_keys`); the evaluator makes exactly one
linear layer's keys resident just before that layer (`LayerKeys.before_step`). Peak key memory
is the relinearisation key plus the largest layer's set; a key several layers share is one file
(loaded again for each of them). OpenFHE merges keys of one tag loaded from several files, and
reading a file costs no memory beyond the keys it holds (measured at ring 2^16). Not for
bootstrapped plans: their bootstrapping keys live in the same OpenFHE map and would be dropped.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

from ciphernav.fhe import backend
from ciphernav.fhe.compile import Plan
from ciphernav.fhe.ops.base import Step
from ciphernav.fhe.ops.bootstrap import BootstrapStep
from ciphernav.fhe.ops.linear import LinearStep


@dataclass
class LayerKeys:
    """One key pair's rotation-key files (rotation -> file, size) and each linear step's keys."""

    cc: object
    files: dict[int, Path]
    sizes: dict[int, int]
    #: step index -> the rotations that step uses
    layers: dict[int, tuple[int, ...]]
    loaded: int | None = None
    load_seconds: float = 0.0

    @property
    def total_bytes(self) -> int:
        return sum(self.sizes.values())

    @property
    def largest_bytes(self) -> int:
        """The largest set one layer makes resident."""
        return max((sum(self.sizes[r] for r in rots) for rots in self.layers.values()), default=0)

    def before_step(self, index: int, step: Step) -> None:
        """Make exactly step `index`'s rotation keys resident (a `run(before_step=...)` hook)."""
        if not isinstance(step, LinearStep) or index == self.loaded:
            return
        backend.clear_rotation_keys(self.cc)
        self.loaded = None
        if index in self.layers:
            t0 = time.perf_counter()
            for r in self.layers[index]:
                backend.load_rotation_keys(self.files[r])
            self.load_seconds += time.perf_counter() - t0
            self.loaded = index


def write_layer_keys(ctx: backend.Context, keys: backend.Keys, plan: Plan, folder: str | Path
                     ) -> LayerKeys:
    """Client: every rotation key of the plan into `folder/rot<r>.keys`, one key in memory at a
    time. Leaves no rotation key resident."""
    if any(isinstance(s, BootstrapStep) for s in plan.steps):
        raise ValueError("per-layer rotation keys are not supported for bootstrapped plans")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    used = {k: step.rotations() for k, step in enumerate(plan.steps)
            if isinstance(step, LinearStep)}
    layers = {k: tuple(sorted(rots)) for k, rots in used.items() if rots}
    files, sizes = {}, {}
    for r in sorted({r for rots in layers.values() for r in rots}):
        backend.clear_rotation_keys(ctx.cc)
        ctx.rotation_keygen(keys, [r])
        files[r] = folder / f"rot{r:+07d}.keys"
        sizes[r] = backend.save_rotation_keys(keys, files[r])
    backend.clear_rotation_keys(ctx.cc)
    return LayerKeys(ctx.cc, files, sizes, layers)
