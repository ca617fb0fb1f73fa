"""Any model file -> a batch policy for closed-loop flight."""

from __future__ import annotations

from pathlib import Path

from ciphernav.rl.policy import load_teacher
from ciphernav.sim.evaluation import BatchPolicy


def load_batch_policy(path: str | Path) -> BatchPolicy:
    """The deterministic policy stored at `path` (a teacher zip written by `ciphernav train`)."""
    from ciphernav.rl.train import teacher_batch_policy

    return teacher_batch_policy(load_teacher(path))
