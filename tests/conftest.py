"""Shared test fixtures."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def insecure_ckks():
    """CKKS settings for fast tests: ring 2^12, NO SECURITY (HEStd_NotSet). Tests only."""
    from ciphernav.config import CKKSConfig

    return CKKSConfig(security_level="HEStd_NotSet", ring_dim=4096)
