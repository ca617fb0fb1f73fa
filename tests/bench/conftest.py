"""Fixtures of the bench scripts' tests."""

from __future__ import annotations

import numpy as np
import pytest

from ciphernav.config import SimConfig
from ciphernav.sim import obstacle_nav
from ciphernav.sim.world import COLUMN, Obstacles


def _wall(cfg: SimConfig, rng) -> Obstacles:
    """Columns from floor to ceiling across the whole corridor at x = 15, touching each other."""
    cy = np.arange(-cfg.corridor_half_width, cfg.corridor_half_width + 1e-9, 1.0)
    n = cy.size
    return Obstacles(np.full(n, COLUMN), np.full(n, 15.0), cy, np.full(n, 0.6),
                     np.full(n, 0.6), np.zeros(n), np.full(n, cfg.ceiling))


@pytest.fixture
def closed_corridor(monkeypatch):
    """Every built-in world made while the test runs is closed by a wall of columns at 15 m."""
    monkeypatch.setattr(obstacle_nav, "generate", _wall)
