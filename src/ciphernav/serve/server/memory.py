"""The server process's allocator: few malloc arenas, and freed uploads given back.

glibc gives each thread that allocates under contention an arena of its own, up to 8 per core.
The server parses each key upload (hundreds of MB at 128-bit) on whichever worker thread
serves it; the memory an upload frees then sits in that thread's arena, where uploads served
by other threads cannot reuse it, and the resident size creeps up upload after upload.
Measured here with `bench/security/fuzz.py --requests 60 --workers 2 --shipped-uploads 12`
(12 hostile key uploads for the shipped student at 128-bit, one at a time): with glibc's
default arenas the server peaked at start-up + 1.26 GB and was still climbing; with 2 arenas
it peaked at start-up + 0.59 GB after the first upload and stayed there.

`limit_arenas` sets the arena cap with `mallopt(M_ARENA_MAX, n)`, the call behind glibc's
MALLOC_ARENA_MAX variable; it must run before the worker threads start. Freed memory still
stays in the arenas (the next upload reuses it) until `malloc_trim(0)` hands it back to the
system: a `Trimmer` thread does that within `period` seconds after each key upload ends
(accepted or refused) or a session is deleted, once nothing refers to the upload any more.
On a C library without these calls (not glibc) they change nothing and say so.
"""

from __future__ import annotations

import ctypes
import threading

#: glibc's `M_ARENA_MAX` parameter number (malloc.h)
M_ARENA_MAX = -8
ARENAS = 2


def limit_arenas(n: int = ARENAS) -> bool:
    """Cap glibc's malloc arenas at `n`; whether the C library took the setting."""
    if n < 1:
        raise ValueError(f"arenas must be >= 1, got {n}")
    mallopt = getattr(ctypes.CDLL(None), "mallopt", None)
    if mallopt is None:
        return False
    return bool(mallopt(M_ARENA_MAX, n))


def trim() -> bool:
    """Give free heap memory back to the system (`malloc_trim(0)`); whether any was."""
    malloc_trim = getattr(ctypes.CDLL(None), "malloc_trim", None)
    return bool(malloc_trim(0)) if malloc_trim is not None else False


class Trimmer:
    """Trims the heap `period` seconds after the last `note()` (an upload ended, a session
    was deleted), in its own thread, so no request waits for it."""

    def __init__(self, period: float = 1.0) -> None:
        if period <= 0:
            raise ValueError(f"period must be positive, got {period}")
        self.period = period
        self.trims = 0
        self._wanted = threading.Event()

    def note(self) -> None:
        """Something large was freed, or will be once the request finishes."""
        self._wanted.set()

    def run(self, stop: threading.Event) -> None:
        """Trim after each `note()` until `stop` is set."""
        while not stop.wait(self.period):
            if self._wanted.is_set():
                self._wanted.clear()
                trim()
                self.trims += 1
