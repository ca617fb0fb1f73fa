"""The frames a model is exported on and measured on, in [0, 1] as the network sees them.

- Calibration: the model flies the first `ExportConfig.calibration_episodes` training-side
  worlds (seeds from `CALIBRATION_SEED`, far below the evaluation seeds and never evaluated on);
  every `calibration_every`-th frame is kept.
- Held-out: a data file's held-out split (`HeldOut.data`), else the frames the model sees
  flying evaluation worlds of `HeldOut.seed` (every 5th frame). `held_out_frames` spreads the
  asked count evenly over that pool, flying one world per 10 frames asked (at least two).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ciphernav.config import ExportConfig
from ciphernav.distill.data import load_dataset
from ciphernav.pipeline.errors import PipelineError
from ciphernav.rl.policies import load_batch_policy
from ciphernav.sim.evaluation import BUILTIN, EnvFactory, evaluation_seed, record_frames

#: the first training-side world calibration flies (the collection's seeds start here too)
CALIBRATION_SEED = 100_000
#: every this many frames of an evaluation world go into the held-out pool
POOL_EVERY = 5


@dataclass(frozen=True)
class HeldOut:
    """Where held-out frames come from: `data`'s held-out split when given, else the worlds of
    evaluation seed `seed`."""

    seed: int = 0
    data: Path | None = None

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"evaluation seed must be >= 0, got {self.seed}")


def calibration_seeds(config: ExportConfig) -> list[int]:
    """The training-side worlds calibration flies."""
    return list(range(CALIBRATION_SEED, CALIBRATION_SEED + config.calibration_episodes))


def calibration_frames(model: Path, config: ExportConfig,
                       world: EnvFactory = BUILTIN) -> np.ndarray:
    """Frames (N, 1, 50, 150) in [0, 1] that the model sees flying `calibration_seeds` of
    `world`."""
    policy = load_batch_policy(model)
    return record_frames(policy, calibration_seeds(config), config.calibration_every,
                         world=world) / 255.0


def held_out_pool(model: Path, worlds: int, source: HeldOut) -> np.ndarray:
    """Held-out frames (uint8): `source.data`'s held-out split, or the frames the model sees
    flying `worlds` evaluation worlds of `source.seed`."""
    if source.data is not None:
        return load_dataset(source.data).split(holdout=True).obs
    seeds = [evaluation_seed(source.seed, e) for e in range(worlds)]
    return record_frames(load_batch_policy(model), seeds, every=POOL_EVERY)


def pool_worlds(samples: int) -> int:
    """Evaluation worlds flown for `samples` held-out frames: one per 10, at least two."""
    return max(2, samples // 10)


def spread(pool: np.ndarray, count: int) -> np.ndarray:
    """`count` frames of `pool` spread evenly over it, scaled to [0, 1]."""
    if len(pool) < count:
        raise PipelineError(f"only {len(pool)} held-out frames available, {count} asked: "
                            f"ask fewer, or give more data")
    return pool[np.linspace(0, len(pool) - 1, count).round().astype(int)] / 255.0


def held_out_frames(model: Path, samples: int, source: HeldOut) -> np.ndarray:
    """`samples` frames in [0, 1] spread evenly over `held_out_pool`."""
    return spread(held_out_pool(model, pool_worlds(samples), source), samples)
