"""OpenMP settings for the whole process, made before anything loads OpenFHE.

OpenMP reads OMP_WAIT_POLICY and OMP_NUM_THREADS once, when the library loads, and the command
modules load OpenFHE as they are imported; so the CLI's entry point and each script under
`bench/` call `configure` first. Passive
waiting by default: measured here on 2 loaded cores, spinning OpenMP threads made a ring-2^12
decision take 1.2-1.7 s instead of 10 ms. `--threads N` (serve, demo) becomes OMP_NUM_THREADS,
so that every thread of the server (uvicorn's workers too) runs OpenFHE with N.
"""

from __future__ import annotations

import os
from collections.abc import Sequence


def threads_option(argv: Sequence[str]) -> str | None:
    """The value of `--threads N` or `--threads=N` in a command line, if any."""
    for i, arg in enumerate(argv):
        if arg == "--threads" and i + 1 < len(argv):
            return argv[i + 1]
        if arg.startswith("--threads="):
            return arg.split("=", 1)[1]
    return None


def configure(argv: Sequence[str], default_threads: str | None = None) -> None:
    """Passive OpenMP waiting (unless set), and `--threads` (else `default_threads`, if given) as
    OMP_NUM_THREADS."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    threads = threads_option(argv) or default_threads
    if threads is not None and threads.isdigit() and int(threads) > 0:
        os.environ["OMP_NUM_THREADS"] = threads
