"""A model run encrypted on held-out frames, with every figure `ciphernav fhe-eval` writes.

`evaluate_model` exports the model (`pipeline.export`), takes the held-out pool
(`pipeline.frames`), checks its activation intervals on it (`pipeline.intervals`), spreads the
asked frames over it and runs them through `fhe.evaluation.evaluate_encrypted` against the
torch layers' outputs. `hft_first_conv` runs the Program's first conv2d by the paper's
Fourier-domain method instead, in its own context, for comparison with the packed kernel.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ciphernav.bench.hft_conv import run_first_conv
from ciphernav.config import CKKSConfig, ExportConfig, to_dict
from ciphernav.export.to_program import calibrate
from ciphernav.fhe.compile import choose_params
from ciphernav.fhe.evaluation import evaluate_encrypted
from ciphernav.fhe.kernels.hft_plan import plan_hft_conv
from ciphernav.fhe.packing import next_pow2
from ciphernav.fhe.program import Program
from ciphernav.pipeline.errors import PipelineError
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


def hft_first_conv(program: Program, frames: np.ndarray, figures: dict[str, Any],
                   config: CKKSConfig | None = None, log: Log = SILENT) -> dict[str, Any]:
    """The Program's first conv2d by the paper's HFT kernel on row-wise ciphertexts, in its
    own context (128-bit unless `config` says otherwise), beside the packed kernel's figures
    for that layer in `figures` (`evaluate_encrypted`'s)."""
    op = program.ops[0] if program.ops else None
    if op is None or op.kind != "conv2d" or op.arrays["weight"].shape[1] != 1:
        raise PipelineError("the HFT convolution takes a Program starting with a 1-channel "
                            "conv2d")
    w, b = op.arrays["weight"], op.arrays["bias"]
    stride, padding = tuple(op.attrs["stride"]), tuple(op.attrs["padding"])
    n = next_pow2(frames.shape[3] + padding[1])
    depth = plan_hft_conv(frames.shape[2:], w, b, stride, padding, 2 * n).depth
    params = choose_params(depth, config or CKKSConfig(), 2 * n)
    if params is None:
        raise PipelineError(f"no 128-bit ring holds the HFT convolution's depth {depth}")
    log.info(f"{op.name} by HFT on row-wise ciphertexts (ring {params.ring_dim})")
    out = run_first_conv(params, w, b, stride, padding, frames)
    packed: dict[str, Any] = next(
        (lay for lay in figures["layers"] if lay["name"] == op.name), {})
    return {"scope": "first conv2d layer only: the paper's HFT convolution on row-wise "
                     "ciphertexts in its own context, against fhe.ops.conv2d; every other "
                     "figure in this file (the whole network) comes from the packed kernels",
            "layer": op.name, **out, "packed_seconds": packed.get("seconds"),
            "packed_mae_vs_plain": packed.get("mae_vs_plain")}
