"""The server's allocator setting (`serve.server.memory`)."""

from __future__ import annotations

import ctypes

import pytest

from ciphernav.serve.server import memory


def test_limit_arenas_is_taken_by_glibc_and_refuses_zero():
    if getattr(ctypes.CDLL(None), "mallopt", None) is None:
        assert memory.limit_arenas() is False
    else:
        assert memory.limit_arenas(2) is True
    with pytest.raises(ValueError, match="arenas must be >= 1"):
        memory.limit_arenas(0)
