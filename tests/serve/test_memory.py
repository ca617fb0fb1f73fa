"""The server's allocator setting (`serve.server.memory`)."""

from __future__ import annotations

import ctypes
import threading
import time

import pytest

from ciphernav.serve.server import memory


def test_limit_arenas_is_taken_by_glibc_and_refuses_zero():
    if getattr(ctypes.CDLL(None), "mallopt", None) is None:
        assert memory.limit_arenas() is False
    else:
        assert memory.limit_arenas(2) is True
    with pytest.raises(ValueError, match="arenas must be >= 1"):
        memory.limit_arenas(0)


def test_trimmer_trims_once_after_each_note_and_stops():
    trimmer = memory.Trimmer(period=0.01)
    stop = threading.Event()
    thread = threading.Thread(target=trimmer.run, args=(stop,))
    thread.start()
    try:
        time.sleep(0.1)
        assert trimmer.trims == 0          # nothing noted, nothing trimmed
        trimmer.note()
        deadline = time.monotonic() + 5
        while trimmer.trims == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(0.1)
        assert trimmer.trims == 1          # one note, one trim
    finally:
        stop.set()
        thread.join(timeout=5)
    assert not thread.is_alive()
    with pytest.raises(ValueError, match="period must be positive"):
        memory.Trimmer(period=0)
