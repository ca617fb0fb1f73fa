"""Figures computed from stored artifacts: the paper's blocks, relative errors, the tanh curve."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ciphernav.report import paper

#: Dense layers of the extractor + shared trunk (the paper's "Linear" block) per network:
#: the convolutional policies have one extractor dense layer and two trunk layers; the
#: FHE-aware student has fc1 and fc2 (its last dense layer is the folded action head).
LINEAR_DENSE = {"fhe_student": 2}
LINEAR_DENSE_DEFAULT = 3

BLOCK_RULE = (
    "Our fhe-eval layers (one row per Program op) are grouped into the paper's blocks in op "
    "order: **convolution** = every op up to the last `conv2d` and the activations that follow "
    "it (conv + folded BatchNorm + ReLU comparator); **linear** = the next dense layers with "
    "their activations: 3 for Teacher/Student1/Student2 (extractor dense + the 2-layer tanh "
    "trunk), 2 for the FHE-aware student; **action head** = everything after (the 3-layer "
    "action head, the paper's 'OpenAI Gym Library Blackbox', or the single action layer). "
    "Block MAE = mean of the per-op MAE vs the plaintext oracle over the block's ops (the "
    "paper's 'layer-wise average'); block time = sum of the per-op median seconds. Our per-op "
    "MAE is against the oracle `fhe.plain` (the same polynomials in numpy), so it is the CKKS "
    "error alone; the approximation error of the polynomials shows in the end-to-end figures "
    "against torch (R2 table)."
)


def layer_blocks(layers: Sequence[dict[str, Any]], model: str) -> dict[str, list[dict]]:
    """The fhe-eval layer rows of `model`, grouped into the paper's three blocks."""
    blocks: dict[str, list[dict]] = {b: [] for b in paper.BLOCKS}
    kinds = [str(r.get("kind", "")) for r in layers]
    convs = [i for i, k in enumerate(kinds) if k.startswith("conv")]
    conv_end = -1
    if convs:
        conv_end = convs[-1]
        while conv_end + 1 < len(kinds) and not kinds[conv_end + 1].startswith(("dense", "conv")):
            conv_end += 1
    n_linear = LINEAR_DENSE.get(model, LINEAR_DENSE_DEFAULT)
    dense_seen = 0
    block = "linear"
    for i, row in enumerate(layers):
        if i <= conv_end:
            blocks["convolution"].append(row)
            continue
        if kinds[i].startswith("dense"):
            dense_seen += 1
            if dense_seen > n_linear:
                block = "action_head"
        blocks[block].append(row)
    return blocks


def block_figures(fhe_eval: dict[str, Any], model: str) -> dict[str, dict[str, Any]]:
    """Per block: mean per-op MAE vs the oracle, summed op seconds, and the op names."""
    out = {}
    for name, rows in layer_blocks(fhe_eval.get("layers", []), model).items():
        maes = [r["mae_vs_plain"] for r in rows if r.get("mae_vs_plain") is not None]
        secs = [r["seconds"] for r in rows if r.get("seconds") is not None]
        out[name] = {"ops": [r.get("name", "?") for r in rows],
                     "mae": float(np.mean(maes)) if maes else None,
                     "seconds": float(np.sum(secs)) if secs else None}
    return out


def relative_errors(encrypted: np.ndarray, plain: np.ndarray, floor: float = 1e-3
                    ) -> tuple[np.ndarray, np.ndarray]:
    """|enc - plain| / |plain| per entry (N, components), and the mask of entries used:
    those with |plain| >= `floor` (a relative error near a zero action means nothing)."""
    enc, ref = np.asarray(encrypted, float), np.asarray(plain, float)
    if enc.shape != ref.shape:
        raise ValueError(f"shapes differ: {enc.shape} vs {ref.shape}")
    if enc.ndim == 1:
        enc, ref = enc[:, None], ref[:, None]
    used = np.abs(ref) >= floor
    rel = np.abs(enc - ref) / np.where(used, np.abs(ref), 1.0)
    return rel, used


def tanh_relative_error(coeffs: Sequence[float], interval: tuple[float, float] = (-2.0, 2.0),
                        points: int = paper.TANH_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """x (`points` evenly spaced on `interval`) and |f(x) - tanh x| / |tanh x| for the power-
    basis polynomial f (lowest degree first). An exact x = 0 is dropped (0/0)."""
    x = np.linspace(interval[0], interval[1], points)
    x = x[x != 0.0]
    f = np.polynomial.polynomial.polyval(x, np.asarray(coeffs, float))
    return x, np.abs(f - np.tanh(x)) / np.abs(np.tanh(x))
