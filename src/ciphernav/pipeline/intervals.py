"""How often held-out activation inputs leave the intervals a Program was calibrated on.

Outside its interval a polynomial of high degree can diverge, and every later layer with it:
the plaintext oracle (`fhe.plain.interval_report`) counts, per activation, the inputs outside
over up to `INTERVAL_FRAMES` held-out frames spread evenly over a pool. Nothing is encrypted.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ciphernav.fhe.plain import interval_report
from ciphernav.fhe.program import Program
from ciphernav.pipeline.frames import spread
from ciphernav.pipeline.log import SILENT, Log

#: most held-out frames the oracle checks for activation inputs outside their intervals
INTERVAL_FRAMES = 500


def interval_warning(report: dict[str, Any]) -> str | None:
    """A line naming each approximating activation whose inputs left its interval in
    `report` (`fhe.plain.interval_report`'s), or None when none did."""
    bad = {k: v for k, v in report["layers"].items() if v["outside"] and v["approximates"]}
    if not bad:
        return None
    detail = ", ".join(f"{k} {v['fraction']:.2e} ({v['outside']} of {v['inputs']})"
                       for k, v in bad.items())
    return (f"warning: activation inputs outside their calibrated interval in "
            f"{report['frames_outside']} of {report['frames']} held-out frames: {detail}; "
            f"there the polynomials (and the encrypted outputs) are not trustworthy")


def interval_check(program: Program, pool: np.ndarray, log: Log = SILENT) -> dict[str, Any]:
    """`fhe.plain.interval_report` over up to INTERVAL_FRAMES frames of `pool` (uint8); the
    `interval_warning`, if any, goes to `log.warn`."""
    report = interval_report(program, spread(pool, min(len(pool), INTERVAL_FRAMES)))
    warning = interval_warning(report)
    if warning is not None:
        log.warn(warning)
    return report


def largest_share(report: dict[str, Any]) -> tuple[str, float] | None:
    """The approximating activation with the largest share of inputs outside, and that share
    (None for a Program without approximations)."""
    shares = {k: v["fraction"] for k, v in report["layers"].items() if v["approximates"]}
    if not shares:
        return None
    worst = max(shares, key=lambda k: shares[k])
    return worst, shares[worst]
