"""The paper's Fourier-domain first convolution measured alone: encrypt, convolve, decrypt.

`run_first_conv` plays client and server in one process: it keys a context and runs the frames
through the measurement loop `fhe.measure` on an `HFTTarget`, which encrypts each frame
row-wise (`kernels.hft_plan.encode_rows`), runs `kernels.conv_hft.apply_hft_conv`, and
compares the decrypted output with the plaintext oracle (`fhe.ops.conv2d.correlate`, same
stride and padding). `hft_first_conv` does so for a Program's first conv2d, the figures
`ciphernav fhe-eval --conv hft` quotes beside the packed kernels' for the same layer.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ciphernav.config import CKKSConfig
from ciphernav.fhe.backend import CKKSParams, Context, Keys
from ciphernav.fhe.compile import choose_params
from ciphernav.fhe.kernels.conv_hft import apply_hft_conv
from ciphernav.fhe.kernels.hft_plan import HFTPlan, decode_output, encode_rows, plan_hft_conv
from ciphernav.fhe.measure import Evaluated, Reference, measure, summarise
from ciphernav.fhe.ops.conv2d import correlate
from ciphernav.fhe.packing import next_pow2
from ciphernav.fhe.program import Program
from ciphernav.pipeline.errors import PipelineError
from ciphernav.pipeline.log import SILENT, Log


@dataclass(frozen=True)
class HFTTarget:
    """One frame (1, H, W) encrypted row-wise, convolved by HFT (one step), decrypted; the
    reference is numpy's convolution. `used` records the levels each output consumed."""

    ctx: Context
    keys: Keys
    plan: HFTPlan
    weight: np.ndarray
    bias: np.ndarray
    stride: tuple[int, int]
    padding: tuple[int, int]
    used: list[int] = field(default_factory=list)

    def encrypt(self, x: np.ndarray) -> list[Any]:
        return [self.ctx.encrypt(self.keys.public, v)
                for v in encode_rows(x, self.plan.n, self.ctx.slots)]

    def evaluate(self, cts: list[Any]) -> Evaluated:
        t0 = time.perf_counter()
        out = apply_hft_conv(self.ctx, self.plan, cts)
        seconds = time.perf_counter() - t0
        self.used.append(max(self.ctx.levels_used(c) for g in out for c in g))
        # the channel groups one after another, as `decode_output` reads them
        return Evaluated([c for g in out for c in g], (seconds,))

    def decrypt(self, cts: list[Any]) -> np.ndarray:
        return decode_output(self.plan, [[self.ctx.decrypt(self.keys.secret, c) for c in cts]])

    def reference(self, x: np.ndarray) -> Reference:
        return Reference(correlate(x, self.weight, self.bias, self.stride, self.padding))


def run_first_conv(params: CKKSParams, weight: np.ndarray, bias: np.ndarray,
                   stride: tuple[int, int], padding: tuple[int, int], frames: np.ndarray,
                   row_levels: int = 2, col_levels: int = 2) -> dict[str, Any]:
    """Encrypt `frames` (N, 1, H, W) row-wise, convolve by HFT, decrypt, compare with numpy
    (the measurement loop `fhe.measure` on an `HFTTarget`).

    `params` must hold `plan_hft_conv(...).depth` levels. Returns the figures: parameters,
    depth planned and used, rotation keys, per-frame seconds, key generation seconds, MAE and
    max abs error against the oracle.
    """
    frames = np.asarray(frames, float)
    h, w = frames.shape[2:]
    (sh, sw), (ph, pw) = stride, padding  # any pair, as tuples (callers may pass lists)
    st, pad = (sh, sw), (ph, pw)
    ctx = Context.create(params)
    plan = plan_hft_conv((h, w), weight, bias, st, pad, ctx.slots, None, row_levels,
                         col_levels)
    if plan.depth > params.depth:
        raise ValueError(f"the HFT convolution needs depth {plan.depth}, params hold "
                         f"{params.depth}")
    t0 = time.perf_counter()
    keys = ctx.keygen()
    ctx.rotation_keygen(keys, plan.rotations())
    keygen = time.perf_counter() - t0
    target = HFTTarget(ctx, keys, plan, weight, bias, st, pad)
    results = measure(target, frames)
    seconds = [r.eval_seconds for r in results]
    worst = summarise(results).max_abs
    return {"ring_dim": params.ring_dim, "depth": params.depth,
            "scaling_bits": params.scaling_bits, "security": params.security_level,
            "row_pad": plan.n, "column_pad": plan.nh, "channel_groups": len(plan.groups),
            "depth_planned": plan.depth, "depth_used": max(target.used),
            "rotation_keys": len(plan.rotations()), "keygen_seconds": keygen,
            "seconds": {"median": float(np.median(seconds)), "all": seconds},
            "mae_vs_plain": float(np.mean([np.mean(np.abs(r.output - r.reference))
                                           for r in results])),
            "max_abs_vs_plain": worst}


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
