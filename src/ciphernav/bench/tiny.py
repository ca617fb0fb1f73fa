"""The tiny Program the service benchmarks serve for quick trials, and its ring from the caller.

`tiny_program(seed)`: a (1, 4, 6) Program (flatten, dense 24 -> 4, odd cubic, dense 4 -> 2),
seeded weights. `tiny_ckks(text)`: the CKKSConfig fields of the ring to compile it on, as JSON
(`--tiny CKKS_JSON` of bench/fleet.py and bench/security/fuzz.py). This module names no ring:
the small insecure one lives in the tests' `insecure_ckks` fixture, and whoever runs a trial
passes its fields. `ring_label(cfg)` names the ring in a benchmark's JSON.
"""

from __future__ import annotations

import json
import re

import numpy as np

from ciphernav.config import CKKSConfig
from ciphernav.fhe import program as P


def tiny_program(seed: int) -> P.Program:
    """The (1, 4, 6) Program, weights drawn from `seed`."""
    rng = np.random.default_rng(seed)
    return P.Program((1, 4, 6), [
        P.flatten("flat"),
        P.dense("fc1", rng.normal(0, 0.2, (4, 24)), rng.normal(0, 0.1, 4)),
        P.poly("act", [0.0, 1.0, 0.0, -0.2], (-2.0, 2.0), replaces="tanh"),
        P.dense("fc2", rng.normal(0, 0.3, (2, 4)), np.asarray([0.1, -0.1])),
        P.output(),
    ])


def tiny_ckks(text: str) -> CKKSConfig:
    """CKKSConfig from a JSON object of its fields (a clear error for anything else)."""
    try:
        fields = json.loads(text)
        if not isinstance(fields, dict):
            raise TypeError("not a JSON object")
        return CKKSConfig(**fields)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"--tiny wants a JSON object of CKKSConfig fields, got {text!r}: "
                         f"{exc}") from None


def ring_label(cfg: CKKSConfig) -> str:
    """'ring 2^k, 128-bit' (the standard's bits) for a benchmark's JSON, or 'ring 2^k, no
    security level (test ring)' for a ring below the standard."""
    bits = re.fullmatch(r"HEStd_(\d+)_classic", cfg.security_level)
    level = f"{bits.group(1)}-bit" if bits else "no security level (test ring)"
    return f"ring 2^{cfg.ring_dim.bit_length() - 1}, {level}"
