"""The server process's allocator: few malloc arenas, so that freed uploads are reused.

glibc gives each thread that allocates under contention an arena of its own, up to 8 per core.
The server parses each key upload (hundreds of MB at 128-bit) on whichever worker thread
serves it; the memory an upload frees then sits in that thread's arena, where uploads served
by other threads cannot reuse it, and the resident size creeps up upload after upload.
Measured here with `bench/security/fuzz.py --requests 60 --workers 2 --shipped-uploads 12`
(12 hostile key uploads for the shipped student at 128-bit, one at a time): with glibc's
default arenas the server peaked at start-up + 1.26 GB and was still climbing; with 2 arenas
it peaked at start-up + 0.59 GB after the first upload and stayed there.

`limit_arenas` sets the arena cap with `mallopt(M_ARENA_MAX, n)`, the call behind glibc's
MALLOC_ARENA_MAX variable; it must run before the worker threads start. On a C library
without `mallopt` (not glibc) it changes nothing and says so.
"""

from __future__ import annotations

import ctypes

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
