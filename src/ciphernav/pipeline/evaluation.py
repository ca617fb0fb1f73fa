"""A model run encrypted on held-out frames, with every figure `ciphernav fhe-eval` writes.

`evaluate_model` exports the model (`pipeline.export`), takes the held-out pool
(`pipeline.frames`), checks its activation intervals on it (`pipeline.intervals`), spreads the
asked frames over it and runs them through `fhe.evaluation.evaluate_encrypted` against the
torch layers' outputs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.config import CKKSConfig, ExportConfig, to_dict
from ciphernav.export.to_program import calibrate
from ciphernav.fhe.evaluation import evaluate_encrypted
from ciphernav.fhe.program import Program
from ciphernav.pipeline.export import export_model
from ciphernav.pipeline.frames import HeldOut, held_out_pool, pool_worlds, spread
from ciphernav.pipeline.intervals import interval_check
from ciphernav.pipeline.log import SILENT, Log


@dataclass(frozen=True)
class MemorySettings:
    """How a large network is fitted into memory: the plaintext cache budget (None: every
    diagonal cached) and a folder for rotation keys on disk (`fhe.keystore`; None: resident)."""

    plaintext_cache_bytes: int | None = None
    key_folder: Path | None = None

    def __post_init__(self) -> None:
        if self.plaintext_cache_bytes is not None and self.plaintext_cache_bytes < 0:
            raise ValueError(f"plaintext_cache_bytes must be >= 0 or None, got "
                             f"{self.plaintext_cache_bytes}")


@dataclass(frozen=True)
class Evaluation:
    """The Program run, the held-out frames it ran on and the figures (fhe-eval's JSON)."""

    program: Program
    frames: np.ndarray
    figures: dict[str, Any]


def evaluate_model(model: Path, samples: int, source: HeldOut, export: ExportConfig,
                   ckks: CKKSConfig, memory: MemorySettings = MemorySettings(),
                   head: bool = True, on_sample: Callable[[int, float], None] | None = None,
                   log: Log = SILENT) -> Evaluation:
    """Export `model`, take `samples` held-out frames of `source` and run them encrypted;
    `on_sample(i, seconds)` after each. The figures are `evaluate_encrypted`'s with the model,
    its kind, the export settings, the ring and key limits, the export's activation choices
    and how often activation inputs leave their intervals on the held-out pool
    (`out_of_range`)."""
    log.info(f"exporting {model}")
    exported = export_model(model, export, head)
    pool = held_out_pool(model, pool_worlds(samples), source)
    frames = spread(pool, samples)
    intervals = interval_check(exported.program, pool, log)
    reference = calibrate(exported.layers, frames)[-1]
    log.info(f"running {samples} frames encrypted (keys are made first)")
    figures = evaluate_encrypted(exported.program, frames, reference, ckks,
                                 plaintext_cache_bytes=memory.plaintext_cache_bytes,
                                 key_folder=memory.key_folder, on_sample=on_sample)
    return Evaluation(exported.program, frames, {
        "model": str(model), "kind": exported.info["kind"], **to_dict(export),
        "max_ring_dim": ckks.max_ring_dim, "max_layer_keys": ckks.max_layer_keys,
        "activations": exported.report.layers, "out_of_range": intervals, **figures})
