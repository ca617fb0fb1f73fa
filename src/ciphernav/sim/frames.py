"""Frame stacking as in the paper: the last frames side by side, oldest on the left."""

from __future__ import annotations

import numpy as np


def depth_to_uint8(depth: np.ndarray, max_depth: float) -> np.ndarray:
    """Depth in metres -> uint8: 0 at the camera, 255 at `max_depth` or beyond."""
    return np.round(np.clip(depth / max_depth, 0.0, 1.0) * 255.0).astype(np.uint8)


class FrameStack:
    """Holds the last `n` frames of shape (h, w) and returns them as one (1, h, n*w) image."""

    def __init__(self, n: int, h: int, w: int) -> None:
        self.n, self.h, self.w = n, h, w
        self._buf = np.zeros((1, h, n * w), dtype=np.uint8)

    def reset(self, frame: np.ndarray) -> np.ndarray:
        """Fill the stack with `frame` n times (the state at reset)."""
        self._check(frame)
        self._buf[0] = np.tile(frame, (1, self.n))
        return self._buf.copy()

    def push(self, frame: np.ndarray) -> np.ndarray:
        """Drop the oldest frame, append `frame` on the right."""
        self._check(frame)
        self._buf[0, :, : -self.w] = self._buf[0, :, self.w :]
        self._buf[0, :, -self.w :] = frame
        return self._buf.copy()

    def _check(self, frame: np.ndarray) -> None:
        if frame.shape != (self.h, self.w) or frame.dtype != np.uint8:
            raise ValueError(
                f"frame must be uint8 of shape {(self.h, self.w)}, got {frame.dtype} {frame.shape}"
            )
